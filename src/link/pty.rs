//! `roboevi firmware-sim`: the simulated firmware on a pseudo-terminal, in
//! real time, so that `roboevi --port /dev/pts/N` drives it like the robot.

use super::Clock;
use super::firmware::FirmwareSim;
use crate::config::Config;
use std::io::{self, Read, Write};
use std::time::{Duration, Instant};

/// What the simulated firmware does besides being a good firmware: the
/// faults it injects and how it boots.
#[derive(Clone, Debug, PartialEq)]
pub struct FirmwareSimOptions {
    /// Report this fingerprint instead of the right one.
    pub fingerprint: Option<u32>,
    /// Report this protocol version instead of the right one.
    pub protocol_version: Option<u16>,
    /// Drop every Nth frame from the host.
    pub drop_every: Option<u32>,
    /// Stop answering this long after the first hello, as if unplugged.
    pub vanish_after_s: Option<f64>,
    /// Stop reading the host after this long while still sending telemetry.
    pub stall_after_s: Option<f64>,
    /// Restart after this long: new boot id, disarmed.
    pub reboot_after_s: Option<f64>,
    /// The air supply goes down then (fault injection) ...
    pub air_loss_after_s: Option<f64>,
    /// ... and comes back then.
    pub air_restore_after_s: Option<f64>,
    /// Flip one bit in every Nth telemetry frame.
    pub corrupt_every: Option<u32>,
    /// Send every Nth telemetry frame after the one that follows it.
    pub reorder_every: Option<u32>,
    /// Hold every telemetry frame this long before sending it.
    pub delay_ms: u64,
    /// Send telemetry that cannot be true, from `lie_after_s` on.
    pub lie: Option<super::firmware::Lie>,
    /// The motors accelerate and brake at only this fraction of what is
    /// reported.
    pub weak_acceleration: Option<f64>,
    /// When `lie` starts, after the first hello.
    pub lie_after_s: Option<f64>,
    /// Telemetry every this many ms.
    pub cycle_ms: u16,
    /// Boot referenced, the carts at home.
    pub referenced: bool,
}

#[cfg(unix)]
pub fn serve(
    config: &Config,
    args: &FirmwareSimOptions,
    out: &mut dyn Write,
) -> Result<(), String> {
    use serialport::SerialPort;
    let (mut master, slave) =
        serialport::TTYPort::pair().map_err(|e| format!("cannot create a pseudo-terminal: {e}"))?;
    let path = slave.name().unwrap_or_default();
    let boot_id =
        std::process::id().wrapping_mul(2_654_435_761) ^ (Instant::now().elapsed().subsec_nanos());
    let mut fw = FirmwareSim::new(config, boot_id);
    if args.lie == Some(super::firmware::Lie::Parameters) {
        fw.lie = args.lie;
    }
    if let Some(f) = args.weak_acceleration {
        fw.weaken_acceleration(config, f);
    }
    if let Some(f) = args.fingerprint {
        fw.fingerprint = f;
    }
    if let Some(v) = args.protocol_version {
        fw.protocol_version = v;
    }
    fw.cycle_ms = args.cycle_ms;
    if !args.referenced {
        fw.boot_unreferenced(config, u64::from(boot_id));
    }
    let cycle = Duration::from_millis(u64::from(args.cycle_ms));
    // A robot's firmware runs on its own microcontroller, which no load
    // on the host delays: ahead of every normal process, where granted,
    // so that a busy machine does not starve the robot it stands in for.
    let realtime = super::clock::ask_realtime();
    writeln!(out, "roboevi firmware simulator on {path}")
        .and_then(|_| writeln!(out, "drive it with: roboevi --port {path}"))
        .and_then(|_| {
            writeln!(
                out,
                "{}",
                if realtime {
                    "real-time scheduling granted: a loaded machine does not delay its cycle"
                } else {
                    "real-time scheduling not granted (run as root or with CAP_SYS_NICE): a loaded machine may delay its cycle"
                }
            )
        })
        .and_then(|_| out.flush())
        .map_err(|e| format!("cannot write the output: {e}"))?;
    // The slave stays open here too, so the device exists before and
    // between consoles.
    let _slave = slave;
    let clock = Clock::start();
    let started = Instant::now();
    let mut next = started;
    let mut buf = [0u8; 512];
    let mut frames_in = 0u32;
    let mut frames_out = 0u32;
    let mut rebooted = false;
    let (mut air_lost, mut air_back) = (false, false);
    let mut held_back: Option<Vec<u8>> = None;
    let mut delayed: std::collections::VecDeque<(Instant, Vec<u8>)> = Default::default();
    // Injected faults count from the first hello, so that they hit a
    // session however long it took to start.
    let mut session_start_s: Option<f64> = None;
    loop {
        let now = clock.now_s();
        let session_s = session_start_s.map_or(0.0, |t| now - t);
        let after =
            |limit: Option<f64>| session_start_s.is_some() && limit.is_some_and(|s| session_s > s);
        if after(args.vanish_after_s) {
            // Unplugged: the device goes away with the process.
            return Ok(());
        }
        if !air_lost && after(args.air_loss_after_s) {
            air_lost = true;
            fw.set_air_supply(false);
            let _ = writeln!(out, "air supply lost (fault injection)");
        }
        if air_lost && !air_back && after(args.air_restore_after_s) {
            air_back = true;
            fw.set_air_supply(true);
            let _ = writeln!(out, "air supply back (fault injection)");
        }
        if !rebooted && after(args.reboot_after_s) {
            rebooted = true;
            fw.restart(boot_id.rotate_left(13) ^ 0x5A5A_5A5A, now);
            let _ = writeln!(out, "firmware restarted (fault injection)");
        }
        if fw.lie.is_none() && args.lie.is_some() && after(Some(args.lie_after_s.unwrap_or(0.0))) {
            fw.lie = args.lie;
        }
        let stalled = after(args.stall_after_s);
        // Wait for bytes no longer than until the next cycle is due (at
        // most 1 ms): a read that blocks past it makes the cycle late, and
        // at a 1 ms cycle a loop late once stays late, its robot's time
        // falling ever further behind the host's.
        let _ = master.set_timeout(
            next.saturating_duration_since(Instant::now())
                .min(Duration::from_millis(1)),
        );
        match master.read(&mut buf) {
            Ok(n) if n > 0 && stalled => {
                // Stalled: the bytes are read and ignored.
                let _ = n;
            }
            Ok(n) if n > 0 => {
                let mut bytes = buf[..n].to_vec();
                if let Some(every) = args.drop_every.filter(|&e| e > 0) {
                    // Drop whole frames: cut out every Nth delimited chunk.
                    let mut kept = Vec::with_capacity(bytes.len());
                    for b in bytes {
                        if b == 0 {
                            frames_in = frames_in.wrapping_add(1);
                        }
                        if !frames_in.is_multiple_of(every) {
                            kept.push(b);
                        }
                    }
                    bytes = kept;
                }
                let reply = fw.receive(&bytes, now);
                // Only a hello is answered: a host has started a session. (Before
                // one opens the port, the terminal echoes our own telemetry.)
                if !reply.is_empty() && session_start_s.is_none() {
                    session_start_s = Some(now);
                }
                if !reply.is_empty() && master.write_all(&reply).is_err() {
                    fw.frame_unsent();
                }
            }
            _ => {}
        }
        if Instant::now() >= next {
            // A cycle's time is its scheduled one, as a firmware's cycle
            // timer gives it: the clock in telemetry steps by exactly one
            // cycle, however late this process was woken.
            let due = (next - started).as_secs_f64();
            next += cycle;
            let mut t = fw.tick(due);
            // What its robot suffers is said where its operator sees it.
            for f in fw.take_faults() {
                let _ = writeln!(io::stderr(), "firmware-sim: fault: {f}");
            }
            frames_out = frames_out.wrapping_add(1);
            if args
                .corrupt_every
                .is_some_and(|e| frames_out.is_multiple_of(e))
            {
                // One bit in the middle of the frame: the CRC must catch it.
                let i = t.len() / 2;
                // Never to zero, which would split the frame instead.
                t[i] ^= if t[i] == 0x10 { 0x11 } else { 0x10 };
            }
            let due = Instant::now() + Duration::from_millis(args.delay_ms);
            if args
                .reorder_every
                .is_some_and(|e| frames_out.is_multiple_of(e))
            {
                held_back = Some(t);
            } else {
                delayed.push_back((due, t));
                if let Some(late) = held_back.take() {
                    delayed.push_back((due, late));
                }
            }
        }
        while delayed.front().is_some_and(|(at, _)| *at <= Instant::now()) {
            if let Some((_, t)) = delayed.pop_front() {
                // Nobody listening fills the buffer; the write then times
                // out (within the 1 ms the read set): the frame is dropped
                // and counted, as a firmware never waits on its port.
                if master.write_all(&t).is_err() {
                    fw.frame_unsent();
                }
            }
        }
    }
}

#[cfg(not(unix))]
pub fn serve(_: &Config, _: &FirmwareSimOptions, _: &mut dyn Write) -> Result<(), String> {
    Err("the firmware simulator needs a Unix pseudo-terminal".into())
}
