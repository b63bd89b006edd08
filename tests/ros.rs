//! The ROS 2 view as a ROS 2 subscriber on rmw_zenoh would receive it, read
//! by a decoder written here from the CDR rules (XCDR1, little-endian), not
//! by the encoder the node uses. No ROS installation is involved: keys,
//! attachments and payloads are checked against rmw_zenoh's format.

use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

struct Node(Child);

impl Drop for Node {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Reads CDR as rmw_zenoh's Fast-CDR writes it: every primitive aligned to
/// its size, counted from the first byte after the 4-byte header.
struct Cdr<'a> {
    body: &'a [u8],
    at: usize,
}

impl<'a> Cdr<'a> {
    fn new(payload: &'a [u8]) -> Cdr<'a> {
        assert_eq!(&payload[..4], &[0, 1, 0, 0], "CDR little-endian header");
        Cdr {
            body: &payload[4..],
            at: 0,
        }
    }
    fn take(&mut self, n: usize) -> &'a [u8] {
        self.at = self.at.div_ceil(n.min(8)) * n.min(8);
        let b = &self.body[self.at..self.at + n];
        self.at += n;
        b
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take(4).try_into().unwrap())
    }
    fn i32(&mut self) -> i32 {
        i32::from_le_bytes(self.take(4).try_into().unwrap())
    }
    fn f64(&mut self) -> f64 {
        f64::from_le_bytes(self.take(8).try_into().unwrap())
    }
    fn bool(&mut self) -> bool {
        self.take(1)[0] != 0
    }
    fn u8(&mut self) -> u8 {
        self.take(1)[0]
    }
    /// Length including the terminating NUL, then the bytes.
    fn string(&mut self) -> String {
        let n = self.u32() as usize;
        let bytes = &self.body[self.at..self.at + n];
        self.at += n;
        assert_eq!(bytes.last(), Some(&0), "NUL-terminated");
        String::from_utf8(bytes[..n - 1].to_vec()).unwrap()
    }
    fn strings(&mut self) -> Vec<String> {
        (0..self.u32()).map(|_| self.string()).collect()
    }
    fn f64s(&mut self) -> Vec<f64> {
        (0..self.u32()).map(|_| self.f64()).collect()
    }
    fn header(&mut self) -> (i32, u32, String) {
        (self.i32(), self.u32(), self.string())
    }
    fn done(&self) {
        assert_eq!(self.at, self.body.len(), "no bytes left over");
    }
}

type Samples = Arc<Mutex<Vec<(String, Vec<u8>, Option<Vec<u8>>)>>>;

fn subscribe(session: &zenoh::Session, key: &str, into: &Samples) -> zenoh::pubsub::Subscriber<()> {
    let into = into.clone();
    session
        .declare_subscriber(key)
        .callback(move |s| {
            into.lock().unwrap().push((
                s.key_expr().as_str().to_string(),
                s.payload().to_bytes().to_vec(),
                s.attachment().map(|a| a.to_bytes().to_vec()),
            ))
        })
        .wait()
        .unwrap()
}

#[test]
fn the_ros_view_publishes_crtk_topics_in_rmw_zenohs_format() {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let _node = Node(
        Command::new(env!("CARGO_BIN_EXE_roboevi"))
            .args([
                "serve",
                "--json",
                "--listen",
                &endpoint,
                "--ros-domain",
                "7",
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let mut cfg = zenoh::Config::default();
    cfg.insert_json5("mode", "\"peer\"").unwrap();
    cfg.insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    cfg.insert_json5("connect/endpoints", &format!("[\"{endpoint}\"]"))
        .unwrap();
    let session = zenoh::open(cfg).wait().unwrap();
    let joint = Samples::default();
    let state = Samples::default();
    let diag = Samples::default();
    // What a ROS 2 subscriber of each type declares on rmw_zenoh (Jazzy).
    let js = "sensor_msgs::msg::dds_::JointState_/RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e";
    let _a = subscribe(&session, &format!("7/roboevi/r1/measured_js/{js}"), &joint);
    let _b = subscribe(
        &session,
        "7/roboevi/r1/operating_state/crtk_msgs::msg::dds_::OperatingState_/*",
        &state,
    );
    let _c = subscribe(
        &session,
        "7/diagnostics/diagnostic_msgs::msg::dds_::DiagnosticArray_/RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e",
        &diag,
    );
    let end = Instant::now() + Duration::from_secs(30);
    while (joint.lock().unwrap().len() < 20
        || diag.lock().unwrap().is_empty()
        || state.lock().unwrap().is_empty())
        && Instant::now() < end
    {
        std::thread::sleep(Duration::from_millis(50));
    }
    let joint = joint.lock().unwrap().clone();
    assert!(joint.len() >= 20, "{} measured_js samples", joint.len());
    let mut seqs = Vec::new();
    let mut gids = std::collections::BTreeSet::new();
    for (_, payload, attachment) in &joint {
        let a = attachment
            .as_ref()
            .expect("rmw_zenoh drops a sample without its attachment");
        assert_eq!(a.len(), 33);
        seqs.push(i64::from_le_bytes(a[..8].try_into().unwrap()));
        let ns = i64::from_le_bytes(a[8..16].try_into().unwrap());
        let now_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_nanos() as i64;
        assert!(
            (now_ns - ns).abs() < 60_000_000_000,
            "source time in Unix ns"
        );
        assert_eq!(a[16], 16, "GID length");
        gids.insert(a[17..].to_vec());
        let mut r = Cdr::new(payload);
        let (sec, nanosec, frame) = r.header();
        assert!(sec > 1_700_000_000 && nanosec < 1_000_000_000);
        assert_eq!(frame, "roboevi/r1");
        assert_eq!(r.strings(), ["insertion", "roll"]);
        let position = r.f64s();
        let velocity = r.f64s();
        assert_eq!((position.len(), velocity.len()), (2, 2));
        assert!(position.iter().chain(&velocity).all(|v| v.is_finite()));
        assert!(r.f64s().is_empty(), "no effort");
        r.done();
    }
    assert!(
        seqs.windows(2).all(|w| w[1] > w[0]),
        "increasing sequence numbers"
    );
    assert_eq!(gids.len(), 1, "one publisher GID");

    let (key, payload, attachment) = state.lock().unwrap()[0].clone();
    assert!(
        key.ends_with("RIHS01_5cc57eea589b217fe5194bf2735b91d4a7f2dd5ac1245ae657f7ea7590c2c80e"),
        "{key}"
    );
    assert_eq!(attachment.map(|a| a.len()), Some(33));
    let mut r = Cdr::new(&payload);
    r.header();
    // Nobody holds control: the node is PAUSED (CRTK for HOLD).
    assert_eq!(r.string(), "PAUSED");
    assert!(r.bool(), "the simulator's carts are referenced (homed)");
    assert!(!r.bool());
    r.done();

    let (_, payload, _) = diag.lock().unwrap()[0].clone();
    let mut r = Cdr::new(&payload);
    r.header();
    assert_eq!(r.u32(), 1, "one status");
    let level = r.u8();
    let name = r.string();
    let message = r.string();
    assert_eq!(level, 1, "WARN while held: {message}");
    assert!(name.contains("roboevi/r1"), "{name}");
    assert!(message.contains("no console holds control"), "{message}");
    let _hardware = r.string();
    let values: Vec<(String, String)> = (0..r.u32()).map(|_| (r.string(), r.string())).collect();
    assert!(
        values.iter().any(|(k, _)| k == "control_rate_hz"),
        "{values:?}"
    );
    r.done();

    // The ROS graph: a node token and a publisher token for measured_js.
    let tokens: Vec<String> = session
        .liveliness()
        .get("@ros2_lv/7/**")
        .timeout(Duration::from_secs(5))
        .wait()
        .unwrap()
        .iter()
        .filter_map(|r| r.result().ok().map(|s| s.key_expr().as_str().to_string()))
        .collect();
    assert!(
        tokens
            .iter()
            .any(|t| t.contains("/NN/%/%roboevi%r1/roboevi")),
        "{tokens:#?}"
    );
    let publisher = tokens
        .iter()
        .find(|t| t.contains("/MP/%/%roboevi%r1/roboevi/%roboevi%r1%measured_js/sensor_msgs::msg::dds_::JointState_/RIHS01_a13e"))
        .unwrap_or_else(|| panic!("{tokens:#?}"));
    // The GID in the attachments is XXH3-128 of that token's key, low then
    // high 64 bits, little-endian (rmw_zenoh's liveliness_utils.cpp).
    let h = xxhash_rust::xxh3::xxh3_128(publisher.as_bytes());
    let mut gid = (h as u64).to_le_bytes().to_vec();
    gid.extend_from_slice(&((h >> 64) as u64).to_le_bytes());
    assert_eq!(gids.into_iter().next().unwrap(), gid);
}
