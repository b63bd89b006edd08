//! The ROS 2 view: the robot's state as CRTK-named topics in rmw_zenoh's
//! wire format, so that a ROS 2 system on `rmw_zenoh_cpp` (Jazzy) sees
//! them with `ros2 topic echo` when its Zenoh router and this node are
//! connected. Publish only: commands reach the robot through the gate.
//!
//! rmw_zenoh's format, per sample: the key `<domain>/<topic>/<dds type>/
//! <RIHS01 type hash>`, a CDR little-endian payload after its 4-byte
//! encapsulation header, and a 33-byte attachment (sequence number, source
//! time, the publisher's 16-byte GID) without which rmw_zenoh drops the
//! sample; liveliness tokens under `@ros2_lv` put the node and its
//! publishers in the ROS graph.

use super::wire::StateFrame;
use crate::control::OperatingState;
use crate::robot::{Axis, CartId, GripState};
use serde::Serialize;
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};

/// The types published, with their Jazzy type hashes (REP 2016, RIHS01).
pub const JOINT_STATE: (&str, &str) = (
    "sensor_msgs::msg::dds_::JointState_",
    "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
);
pub const DIAGNOSTIC_ARRAY: (&str, &str) = (
    "diagnostic_msgs::msg::dds_::DiagnosticArray_",
    "RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e",
);
pub const OPERATING_STATE: (&str, &str) = (
    "crtk_msgs::msg::dds_::OperatingState_",
    "RIHS01_5cc57eea589b217fe5194bf2735b91d4a7f2dd5ac1245ae657f7ea7590c2c80e",
);

/// builtin_interfaces/Time.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    pub fn from_unix_s(t: f64) -> Time {
        let sec = t.floor();
        Time {
            sec: sec as i32,
            nanosec: ((t - sec) * 1e9) as u32,
        }
    }
}

/// std_msgs/Header.
#[derive(Clone, Debug, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// sensor_msgs/JointState (SI units: m, rad, m/s, rad/s).
#[derive(Clone, Debug, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct JointState {
    pub header: Header,
    pub name: Vec<String>,
    pub position: Vec<f64>,
    pub velocity: Vec<f64>,
    pub effort: Vec<f64>,
}

/// crtk_msgs/OperatingState.
#[derive(Clone, Debug, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct CrtkOperatingState {
    pub header: Header,
    pub state: String,
    pub is_homed: bool,
    pub is_busy: bool,
}

/// diagnostic_msgs/KeyValue.
#[derive(Clone, Debug, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct KeyValue {
    pub key: String,
    pub value: String,
}

/// diagnostic_msgs/DiagnosticStatus (level: 0 OK, 1 WARN, 2 ERROR, 3 STALE).
#[derive(Clone, Debug, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct DiagnosticStatus {
    pub level: u8,
    pub name: String,
    pub message: String,
    pub hardware_id: String,
    pub values: Vec<KeyValue>,
}

/// diagnostic_msgs/DiagnosticArray.
#[derive(Clone, Debug, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct DiagnosticArray {
    pub header: Header,
    pub status: Vec<DiagnosticStatus>,
}

/// A message as rmw_zenoh carries it: the CDR little-endian encapsulation
/// header, then the CDR body.
pub fn cdr<T: Serialize>(msg: &T) -> Vec<u8> {
    let mut out = vec![0x00, 0x01, 0x00, 0x00];
    // Our messages hold strings and numbers only: they always encode.
    if let Ok(body) = cdr_encoding::to_vec::<T, byteorder::LittleEndian>(msg) {
        out.extend_from_slice(&body);
    }
    out
}

/// rmw_zenoh's attachment: sequence number, source time (ns since the Unix
/// epoch), then the GID's length (16) and the GID.
pub fn attachment(seq: i64, unix_ns: i64, gid: &[u8; 16]) -> Vec<u8> {
    let mut a = Vec::with_capacity(33);
    a.extend_from_slice(&seq.to_le_bytes());
    a.extend_from_slice(&unix_ns.to_le_bytes());
    a.push(16);
    a.extend_from_slice(gid);
    a
}

/// A GID as rmw_zenoh derives it: XXH3-128 of the entity's liveliness key,
/// low 64 bits then high, little-endian.
pub fn gid(liveliness_key: &str) -> [u8; 16] {
    let h = xxhash_rust::xxh3::xxh3_128(liveliness_key.as_bytes());
    let mut g = [0u8; 16];
    g[..8].copy_from_slice(&(h as u64).to_le_bytes());
    g[8..].copy_from_slice(&((h >> 64) as u64).to_le_bytes());
    g
}

/// The data key of a topic (`/roboevi/r1/measured_js`) of a type.
pub fn topic_key(domain: u32, topic: &str, ty: (&str, &str)) -> String {
    format!(
        "{domain}/{}/{}/{}",
        topic.trim_start_matches('/'),
        ty.0,
        ty.1
    )
}

const NODE: &str = "roboevi";
/// rmw_zenoh's compact QoS of a publisher: reliable, volatile, keep last 7
/// (its default profile).
const QOS: &str = "::,7:,:,:,,";

struct Topic {
    publisher: zenoh::pubsub::Publisher<'static>,
    gid: [u8; 16],
    seq: i64,
    _token: zenoh::liveliness::LivelinessToken,
}

impl Topic {
    fn put(&mut self, payload: Vec<u8>) {
        self.seq += 1;
        let unix_ns = (super::wall_s() * 1e9) as i64;
        let _ = self
            .publisher
            .put(payload)
            .attachment(attachment(self.seq, unix_ns, &self.gid))
            .wait();
    }
}

/// The topics of one robot node.
pub struct RosView {
    measured_js: Topic,
    carts_js: Topic,
    grippers_js: Topic,
    setpoint_js: Topic,
    operating_state: Topic,
    diagnostics: Topic,
    last_diagnostics_s: f64,
    last_state: Option<(OperatingState, Option<String>)>,
    _node: zenoh::liveliness::LivelinessToken,
}

impl RosView {
    /// Declares the node and its publishers in ROS domain `domain`, under
    /// the namespace `/roboevi/<robot>`.
    pub fn new(session: &zenoh::Session, robot: &str, domain: u32) -> Result<RosView, String> {
        let zid = session.zid().to_string();
        let ns = format!("/roboevi/{robot}");
        let ns_key = ns.replace('/', "%");
        let node_key = format!("@ros2_lv/{domain}/{zid}/0/0/NN/%/{ns_key}/{NODE}");
        let node = session
            .liveliness()
            .declare_token(node_key)
            .wait()
            .map_err(|e| e.to_string())?;
        let mut entity = 0;
        let mut topic = |name: &str, ty: (&str, &str)| -> Result<Topic, String> {
            entity += 1;
            let fq = if name.starts_with('/') {
                name.to_string()
            } else {
                format!("{ns}/{name}")
            };
            let lv = format!(
                "@ros2_lv/{domain}/{zid}/0/{entity}/MP/%/{ns_key}/{NODE}/{}/{}/{}/{QOS}",
                fq.replace('/', "%"),
                ty.0,
                ty.1
            );
            let publisher = session
                .declare_publisher(topic_key(domain, &fq, ty))
                .priority(Priority::Data)
                .congestion_control(CongestionControl::Drop)
                .wait()
                .map_err(|e| e.to_string())?;
            let token = session
                .liveliness()
                .declare_token(lv.clone())
                .wait()
                .map_err(|e| e.to_string())?;
            Ok(Topic {
                publisher,
                gid: gid(&lv),
                seq: 0,
                _token: token,
            })
        };
        Ok(RosView {
            measured_js: topic("measured_js", JOINT_STATE)?,
            carts_js: topic("carts/measured_js", JOINT_STATE)?,
            grippers_js: topic("grippers/measured_js", JOINT_STATE)?,
            setpoint_js: topic("setpoint_js", JOINT_STATE)?,
            operating_state: topic("operating_state", OPERATING_STATE)?,
            diagnostics: topic("/diagnostics", DIAGNOSTIC_ARRAY)?,
            last_diagnostics_s: f64::NEG_INFINITY,
            last_state: None,
            _node: node,
        })
    }

    pub fn publish(&mut self, frame: &StateFrame) {
        for (topic, msg) in [
            (&mut self.measured_js, measured_js(frame)),
            (&mut self.carts_js, carts_js(frame)),
            (&mut self.grippers_js, grippers_js(frame)),
            (&mut self.setpoint_js, setpoint_js(frame)),
        ] {
            topic.put(cdr(&msg));
        }
        let state = (frame.gate.state, frame.gate.hold.clone());
        // On change, and with the diagnostics once a second (a late
        // subscriber learns it within a second).
        let due = frame.sent_s - self.last_diagnostics_s >= 1.0;
        if self.last_state.as_ref() != Some(&state) || due {
            self.operating_state.put(cdr(&operating_state(frame)));
            self.last_state = Some(state);
        }
        if due {
            self.last_diagnostics_s = frame.sent_s;
            self.diagnostics.put(cdr(&diagnostics(frame)));
        }
    }
}

fn header(frame: &StateFrame) -> Header {
    Header {
        stamp: Time::from_unix_s(super::wall_s()),
        frame_id: format!("roboevi/{}", frame.robot),
    }
}

/// The instrument: insertion (m) and roll (rad).
pub fn measured_js(frame: &StateFrame) -> JointState {
    let r = &frame.report;
    JointState {
        header: header(frame),
        name: vec!["insertion".into(), "roll".into()],
        position: vec![r.instrument.trans / 1e3, r.instrument.rot.to_radians()],
        velocity: vec![
            r.instrument_velocity.trans / 1e3,
            r.instrument_velocity.rot.to_radians(),
        ],
        effort: vec![],
    }
}

fn si(axis: Axis, v: f64) -> f64 {
    match axis {
        Axis::Translation => v / 1e3,
        Axis::Rotation => v.to_radians(),
    }
}

const CART_JOINTS: [&str; 4] = ["a_translation", "a_rotation", "b_translation", "b_rotation"];

/// Each cart's axes (m, rad), A then B.
pub fn carts_js(frame: &StateFrame) -> JointState {
    let mut js = JointState {
        header: header(frame),
        name: CART_JOINTS.iter().map(|s| s.to_string()).collect(),
        ..Default::default()
    };
    if let Some(t) = &frame.report.telemetry {
        for c in CartId::ALL {
            for a in Axis::ALL {
                js.position.push(si(a, t.carts[c].axes[a].position));
                js.velocity.push(si(a, t.carts[c].axes[a].velocity));
            }
        }
    } else {
        // Unknown: the header's stamp says so (CRTK: invalid data).
        js.header.stamp = Time::default();
    }
    js
}

/// The grippers as CRTK joints: 1 clamped, 0 released, 0.5 on the way.
pub fn grippers_js(frame: &StateFrame) -> JointState {
    let mut js = JointState {
        header: header(frame),
        name: vec!["a".into(), "b".into()],
        ..Default::default()
    };
    match &frame.report.telemetry {
        Some(t) => {
            js.position = CartId::ALL
                .iter()
                .map(|&c| match t.carts[c].grip {
                    GripState::Clamped => 1.0,
                    GripState::Released => 0.0,
                    GripState::Clamping | GripState::Releasing => 0.5,
                })
                .collect()
        }
        None => js.header.stamp = Time::default(),
    }
    js
}

/// The instrument velocity the drive commanded on this step (m/s, rad/s).
pub fn setpoint_js(frame: &StateFrame) -> JointState {
    let v = frame.report.drive.map(|d| d.commanded).unwrap_or_default();
    JointState {
        header: header(frame),
        name: vec!["insertion".into(), "roll".into()],
        position: vec![],
        velocity: vec![si(Axis::Translation, v.trans), si(Axis::Rotation, v.rot)],
        effort: vec![],
    }
}

/// CRTK's state: HOLD is PAUSED, an E-STOP FAULT.
pub fn operating_state(frame: &StateFrame) -> CrtkOperatingState {
    let unreferenced = frame.report.drive.is_some_and(|d| d.unreferenced);
    CrtkOperatingState {
        header: header(frame),
        state: match frame.gate.state {
            OperatingState::Enabled => "ENABLED",
            OperatingState::Paused => "PAUSED",
            OperatingState::Fault => "FAULT",
        }
        .into(),
        is_homed: !unreferenced,
        is_busy: frame.report.drive.is_some_and(|d| d.reference.is_some()),
    }
}

/// Link and gate health on `/diagnostics`.
pub fn diagnostics(frame: &StateFrame) -> DiagnosticArray {
    let r = &frame.report;
    let g = &frame.gate;
    let (level, message) = match (&r.link_error, g.state) {
        (Some(e), _) => (2, e.to_string()),
        (None, OperatingState::Fault) => (2, "E-STOP".to_string()),
        (None, OperatingState::Paused) => (1, g.hold.clone().unwrap_or_default()),
        (None, OperatingState::Enabled) => (0, "OK".to_string()),
    };
    let mut values = vec![
        KeyValue {
            key: "control_rate_hz".into(),
            value: format!("{:.1}", r.rate_hz),
        },
        KeyValue {
            key: "worst_period_ms".into(),
            value: format!("{:.2}", r.worst_period_s * 1e3),
        },
        KeyValue {
            key: "holder".into(),
            value: g
                .holder
                .as_ref()
                .map_or("none".into(), |h| h.console.clone()),
        },
        KeyValue {
            key: "loop_age_ms".into(),
            value: g.loop_age_ms.map_or("-".into(), |a| format!("{a:.1}")),
        },
        KeyValue {
            key: "refused_frames".into(),
            value: g.refused.to_string(),
        },
    ];
    if let Some(h) = &r.link_health {
        values.push(KeyValue {
            key: "rtt_ms".into(),
            value: h.rtt_ms.map_or("-".into(), |v| format!("{v:.2}")),
        });
        values.push(KeyValue {
            key: "lost_frames".into(),
            value: h.lost_frames.to_string(),
        });
        values.push(KeyValue {
            key: "bad_frames".into(),
            value: (h.bad_frames_in + h.bad_frames_out).to_string(),
        });
    }
    DiagnosticArray {
        header: header(frame),
        status: vec![DiagnosticStatus {
            level,
            name: format!("roboevi/{}: link and gate", frame.robot),
            message,
            hardware_id: format!("roboevi/{}", frame.robot),
            values,
        }],
    }
}
