//! Recordings read by others: the official Python MCAP reader, through the
//! recipe the README gives (`assets/read_recording.py`), reads whole and cut
//! recordings message for message as roboevi does.

use roboevi::config::Config;
use roboevi::control::{ControlLoop, OperatorCommand};
use roboevi::link::SimLink;
use roboevi::record::{Recorder, SessionInfo, Stream};
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

mod common;
use common::{run_recorded, scratch, translation_steps};

const RECIPE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/read_recording.py");

/// Messages per topic as roboevi reads them (the session included).
fn ours(path: &Path) -> BTreeMap<String, u64> {
    let mut s = Stream::open(path).unwrap();
    let mut counts = BTreeMap::from([("/session".to_string(), 1)]);
    for stamp in s.by_ref() {
        let topic = match stamp.entry {
            roboevi::record::Entry::Control(_) => "/control",
            roboevi::record::Entry::Experiment(_) => "/experiment",
            roboevi::record::Entry::Log(_) => "/log",
            roboevi::record::Entry::Mode(_) => "/mode",
            _ => "other",
        };
        *counts.entry(topic.to_string()).or_default() += 1;
    }
    counts
}

/// The same, by the Python recipe; None where Python's mcap is absent.
fn theirs(path: &Path) -> Option<BTreeMap<String, u64>> {
    let o = Command::new("python3")
        .arg(RECIPE)
        .arg(path)
        .output()
        .ok()?;
    let err = String::from_utf8_lossy(&o.stderr);
    if !o.status.success() && err.contains("No module named 'mcap'") {
        return None;
    }
    assert!(o.status.success(), "{err}");
    Some(serde_json::from_slice(&o.stdout).unwrap())
}

#[test]
fn the_official_python_reader_reads_whole_and_cut_recordings() {
    let dir = scratch("python");
    let config = Config::default();
    let p = translation_steps(10.0, 20.0, 1);
    let (_, rec) = run_recorded(&dir, &p);
    let bytes = std::fs::read(&rec.path).unwrap();
    // Cut inside its last chunk, and inside its summary.
    let half = dir.join("half.mcap");
    std::fs::write(&half, &bytes[..bytes.len() / 2]).unwrap();
    let end = dir.join("end.mcap");
    std::fs::write(&end, &bytes[..bytes.len() - 100]).unwrap();
    // As a kill leaves it: the recorder still writing, never closed.
    let live = dir.join("live.mcap");
    let mut r = Recorder::create(&live, &SessionInfo::new("console", &config, "SIM")).unwrap();
    let mut c = ControlLoop::new(&config, Box::new(SimLink::new(&config)));
    let start = std::time::Instant::now();
    while start.elapsed().as_secs_f64() < 0.8 {
        let t = start.elapsed().as_secs_f64();
        r.write_report(&c.tick(t, &OperatorCommand::halt(t)));
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    let killed = dir.join("killed.mcap");
    std::fs::copy(&live, &killed).unwrap();
    drop(r);
    for file in [&rec.path, &half, &end, &killed] {
        let ours = ours(file);
        if file != &half {
            assert!(ours.get("/control") > Some(&50), "{file:?}: {ours:?}");
        }
        match theirs(file) {
            Some(theirs) => assert_eq!(ours, theirs, "{file:?}"),
            None => {
                eprintln!("skipped: Python's mcap is not installed (pip install mcap)");
                return;
            }
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// The README shows the recipe the test runs, word for word.
#[test]
fn the_readme_gives_the_recipe_that_is_tested() {
    let readme =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/README.md")).unwrap();
    let recipe = std::fs::read_to_string(RECIPE).unwrap();
    let body = recipe.split("\n\n\ndef messages").nth(1).unwrap();
    assert!(
        readme.contains(&format!(
            "def messages{}",
            body.split("\n\n\nif __name__").next().unwrap()
        )),
        "the README's Python recipe differs from assets/read_recording.py"
    );
}
