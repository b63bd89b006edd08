use super::*;

/// A disk that takes `room` bytes, then is full.
struct Full {
    room: usize,
    at: u64,
}
impl Write for Full {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        if self.room < b.len() {
            return Err(std::io::Error::other("No space left on device"));
        }
        self.room -= b.len();
        self.at += b.len() as u64;
        Ok(b.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}
/// Appends only: where it is is all it can tell.
impl std::io::Seek for Full {
    fn seek(&mut self, to: std::io::SeekFrom) -> std::io::Result<u64> {
        match to {
            std::io::SeekFrom::Current(0) | std::io::SeekFrom::End(0) => Ok(self.at),
            _ => Err(std::io::Error::other("cannot seek")),
        }
    }
}

#[test]
fn a_failing_disk_is_an_error_naming_the_file_and_told_once() {
    let info = SessionInfo::new("console", &Config::default(), "SIM");
    let e = start(Full { room: 100, at: 0 }, &info, 0).err().unwrap();
    assert_eq!(e, "No space left on device");
    let out = start(
        Full {
            room: 20_000,
            at: 0,
        },
        &info,
        0,
    )
    .unwrap();
    let (tx, rx) = mpsc::sync_channel(4);
    // Bytes that do not compress.
    let mut x = 0x2545_f491_4f6c_dd1du64;
    let noise: Vec<u8> = (0..30_000)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 32) as u8
        })
        .collect();
    tx.send(Job::Record(Topic::Log, 1, 0, noise)).unwrap();
    tx.send(Job::Close).unwrap();
    let e = write_loop(rx, out, "s.mcap").unwrap_err();
    assert_eq!(
        e,
        "cannot write the recording s.mcap: No space left on device"
    );

    let path = std::env::temp_dir().join(format!("roboevi-unit-{}.mcap", std::process::id()));
    let _ = std::fs::remove_file(&path);
    let info = SessionInfo::new("console", &Config::default(), "SIM");
    let mut r = Recorder::create(&path, &info).unwrap();
    assert_eq!(r.problem(), None);
    r.dropped = 3;
    assert_eq!(
        r.problem().as_deref(),
        Some("3 messages lost: the disk falls behind")
    );
    r.dropped = 5;
    assert_eq!(r.problem(), None, "not again within seconds");
    *r.failure.lock().unwrap() = Some("cannot write the recording x: full".into());
    assert_eq!(
        r.problem().as_deref(),
        Some("cannot write the recording x: full; the session goes on without it")
    );
    assert_eq!(r.problem(), None, "told once");
    drop(r);
    let _ = std::fs::remove_file(&path);
}

/// A fresh lossless recorder in the temporary directory, and the
/// control loop on the simulator whose reports it is to write.
fn recording_a_simulator(tag: &str) -> (PathBuf, Recorder, crate::control::ControlLoop) {
    let path = std::env::temp_dir().join(format!("roboevi-unit-{tag}-{}.mcap", std::process::id()));
    let _ = std::fs::remove_file(&path);
    let config = Config::default();
    let info = SessionInfo::new("console", &config, "SIM");
    let r = Recorder::create(&path, &info).unwrap().lossless();
    let c = crate::control::ControlLoop::new(&config, Box::new(crate::link::SimLink::new(&config)));
    (path, r, c)
}

/// What a kill leaves: the file as it is on disk while the recorder
/// still runs (never closed). Written to for 1.5 s in real time, then
/// read at once: everything up to a quarter second before the last
/// message is there (plus 60 ms for the writer thread to be scheduled
/// on a loaded machine).
#[test]
fn a_kill_loses_at_most_the_last_quarter_second() {
    let (path, mut r, mut c) = recording_a_simulator("kill");
    let halt = crate::control::OperatorCommand::halt(0.0);
    let start = std::time::Instant::now();
    let mut last_s = 0.0;
    while start.elapsed().as_secs_f64() < 1.5 {
        last_s = start.elapsed().as_secs_f64();
        r.write_report(&c.tick(last_s, &halt));
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    let copy = path.with_extension("killed.mcap");
    std::fs::copy(&path, &copy).unwrap();
    let rec = Recording::read(&copy).expect("a cut recording reads");
    assert!(rec.damage.is_some(), "never closed, so cut");
    let lost = last_s - rec.end_s();
    assert!(
        lost <= FLUSH_EVERY.as_secs_f64() + 0.06,
        "{lost:.3} s lost (last message at {last_s:.3} s)"
    );
    drop(r);
    let _ = std::fs::remove_file(&path);
    let _ = std::fs::remove_file(&copy);
}

/// A value that is not a number is written as null and cannot be read
/// back as one; it costs that message, never the rest of the session.
#[test]
fn one_bad_value_costs_one_message_not_the_rest() {
    let (path, mut r, mut c) = recording_a_simulator("nan");
    let halt = crate::control::OperatorCommand::halt(0.0);
    for i in 0..30 {
        let t = i as f64 * 0.005;
        let mut report = c.tick(
            t,
            &crate::control::OperatorCommand {
                issued_s: t,
                ..halt
            },
        );
        if i == 10 {
            report.ideal.trans = f64::NAN;
        }
        r.write_report(&report);
    }
    r.close().unwrap();
    let rec = Recording::read(&path).unwrap();
    assert_eq!(rec.controls().count(), 29, "{:?}", rec.damage);
    assert!((rec.controls().last().unwrap().time_s - 29.0 * 0.005).abs() < 1e-9);
    let d = rec.damage.unwrap();
    assert!(
        d.contains("1 message skipped, the first: message 11 on /control does not parse"),
        "{d}"
    );
    let _ = std::fs::remove_file(&path);
}

#[test]
fn utc_stamps_are_calendar_dates() {
    assert_eq!(utc_stamp(0.0), "1970-01-01T00:00:00Z");
    // 2026-12-14 18:20:51 UTC.
    assert_eq!(utc_stamp(1_797_272_451.0), "2026-12-14T18:20:51Z");
    assert_eq!(utc_stamp(951_782_400.0), "2000-02-29T00:00:00Z");
    assert_eq!(
        file_name("session", 1_797_272_451.0),
        "session-2026-12-14T18-20-51Z.mcap"
    );
}
