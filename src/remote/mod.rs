//! Remote operation over Zenoh: a robot node next to the robot (`roboevi
//! serve`) owns the link, the control loop and the drive, and gates every
//! command itself (`gate`); consoles anywhere reach it through the same
//! control seam as the in-process control thread (`client`); a ROS 2 view
//! publishes the robot's state in rmw_zenoh's format (`ros`).
//!
//! The control thread never touches the network: frames arrive through a
//! bounded queue it drains each period, states leave through another, and
//! Zenoh's own threads do the rest.

pub mod bench;
pub mod client;
pub mod gate;
pub mod node;
pub mod ros;
pub mod wire;

pub use client::{ConnectOptions, RemoteSeam};
pub use gate::{Gate, GateConfig};
pub use node::{ServeOptions, serve};
pub use wire::Role;

/// The robot's name in the keys when none is given.
pub const DEFAULT_ROBOT: &str = "r1";
/// The node's endpoint when none is given.
pub const DEFAULT_LISTEN: &str = "tcp/0.0.0.0:7448";

/// A Zenoh session for roboevi: peer to peer, no multicast scouting (no
/// uncontrolled discovery between robots on one network), listening on or
/// connecting to the given endpoints.
fn session(listen: &[String], connect: &[String]) -> Result<zenoh::Session, String> {
    use zenoh::Wait;
    let mut cfg = zenoh::Config::default();
    let set = |cfg: &mut zenoh::Config, key: &str, value: String| {
        cfg.insert_json5(key, &value)
            .map_err(|e| format!("zenoh configuration {key} = {value}: {e}"))
    };
    set(&mut cfg, "mode", "\"peer\"".into())?;
    set(&mut cfg, "scouting/multicast/enabled", "false".into())?;
    let list = |eps: &[String]| serde_json::to_string(eps).unwrap_or_else(|_| "[]".into());
    set(&mut cfg, "listen/endpoints", list(listen))?;
    set(&mut cfg, "connect/endpoints", list(connect))?;
    zenoh::open(cfg).wait().map_err(|e| e.to_string())
}

/// A publisher for the control path's traffic (commands, states): the
/// highest priority, never batched, and a sample that finds the queue full
/// is dropped rather than waited for (the stream's sequence numbers show
/// the gap; the next sample supersedes it).
fn control_publisher(
    session: &zenoh::Session,
    key: String,
) -> Result<zenoh::pubsub::Publisher<'static>, String> {
    use zenoh::Wait;
    use zenoh::qos::{CongestionControl, Priority};
    session
        .declare_publisher(key)
        .priority(Priority::RealTime)
        .congestion_control(CongestionControl::Drop)
        .express(true)
        .wait()
        .map_err(|e| e.to_string())
}

/// Seconds since the Unix epoch.
pub fn wall_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// Whether `endpoint` looks like a Zenoh endpoint this build can use
/// (`tcp/HOST:PORT`), with the reason when not.
pub fn check_endpoint(endpoint: &str) -> Result<(), String> {
    let Some(addr) = endpoint.strip_prefix("tcp/") else {
        return Err(format!(
            "endpoint {endpoint:?}: only tcp/HOST:PORT is supported (for example tcp/127.0.0.1:7448)"
        ));
    };
    let (host, port) = addr
        .rsplit_once(':')
        .ok_or_else(|| format!("endpoint {endpoint:?}: no port (tcp/HOST:PORT)"))?;
    if host.is_empty() {
        return Err(format!("endpoint {endpoint:?}: no host (tcp/HOST:PORT)"));
    }
    port.parse::<u16>().map_err(|_| {
        format!("endpoint {endpoint:?}: port {port:?} is not a number from 0 to 65535")
    })?;
    Ok(())
}
