//! Recordings, the tracking experiment and the navigation trials, through
//! the library and the binary (external measurements: `analyze.rs`).

use roboevi::config::Config;
use roboevi::experiment::{Protocol, StepEvent, report};
use roboevi::record::{Entry, Recording};
use roboevi::robot::Axis;
use std::process::Command;

mod common;
use common::{run_recorded, scratch, translation_steps};

/// A short protocol: one instrument, +-10 mm/s over 20 mm, +30 deg/s over
/// 45 deg.
fn short_protocol(config: &Config) -> Protocol {
    Protocol {
        trans_mm_s: vec![-10.0, 10.0],
        distance_mm: 20.0,
        rot_deg_s: vec![30.0],
        angle_deg: 45.0,
        repetitions: 1,
        instruments: vec![0],
    }
    .tap_check(config)
}

trait Checked {
    fn tap_check(self, config: &Config) -> Self;
}

impl Checked for Protocol {
    fn tap_check(self, config: &Config) -> Self {
        self.check(config).unwrap();
        self
    }
}

fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0);
    (m, var.sqrt())
}

#[test]
fn retractions_follow_insertions_and_impossible_protocols_are_named() {
    let config = Config::default();
    let p = short_protocol(&config);
    let order: Vec<(Axis, f64)> = p
        .steps(&config)
        .iter()
        .map(|s| (s.axis, s.velocity))
        .collect();
    assert_eq!(
        order,
        vec![
            (Axis::Translation, 10.0),
            (Axis::Translation, -10.0),
            (Axis::Rotation, 30.0)
        ]
    );
    let only_back = Protocol {
        trans_mm_s: vec![-5.0],
        ..p.clone()
    };
    let e = only_back.check(&config).unwrap_err();
    assert!(e.contains("past where it was loaded"), "{e}");
    let too_fast = Protocol {
        rot_deg_s: vec![500.0],
        ..p
    };
    let e = too_fast.check(&config).unwrap_err();
    assert!(e.contains("rotation velocity 500 deg/s"), "{e}");
}

/// The reference, computed here another way: the commanded velocity
/// followed at the axis's acceleration in 1000 small steps per period.
fn substepped(v0: f64, commanded: f64, dt: f64, a: f64) -> (f64, f64) {
    let (mut v, mut x) = (v0, 0.0);
    let h = dt / 1000.0;
    for _ in 0..1000 {
        let next = v + (commanded - v).clamp(-a * h, a * h);
        x += 0.5 * (v + next) * h;
        v = next;
    }
    (v, x)
}

/// The table's figures, computed again here from the recording's raw
/// control reports: each step's true displacement against the
/// acceleration-limited command and against the instant ideal, from the
/// step's start event to its end event.
#[test]
fn the_report_matches_values_computed_from_the_recording_and_the_headless_simulator() {
    let dir = scratch("report");
    let config = Config::default();
    let p = short_protocol(&config);
    let (run, rec) = run_recorded(&dir, &p);
    assert!(
        !run.interrupted && run.problems.is_empty(),
        "{:?}",
        run.problems
    );
    assert_eq!(run.results.len(), 3);
    let acceleration = |a: Axis| match a {
        Axis::Translation => config.translation.acceleration_mm_s2,
        Axis::Rotation => config.rotation.acceleration_deg_s2,
    };

    // Independently: walk the recording.
    struct Open {
        velocity: f64,
        axis: Axis,
        /// Against the reference, against the ideal.
        errors: Vec<f64>,
        ideal_errors: Vec<f64>,
        /// Ideal and truth at the start.
        base: (f64, f64),
        /// The reference: velocity, displacement, and the last report's
        /// time and command.
        reference: (f64, f64),
        last: (f64, f64),
    }
    let mut per_step: Vec<Open> = Vec::new();
    let mut open: Option<Open> = None;
    let mut last_control: Option<roboevi::control::ControlReport> = None;
    let commanded =
        |r: &roboevi::control::ControlReport, a: Axis| r.drive.map_or(0.0, |d| d.commanded[a]);
    for e in &rec.entries {
        match &e.entry {
            Entry::Experiment(StepEvent::Start { step }) => {
                let r = last_control.as_ref().unwrap();
                open = Some(Open {
                    velocity: step.velocity,
                    axis: step.axis,
                    errors: Vec::new(),
                    ideal_errors: Vec::new(),
                    base: (r.ideal[step.axis], r.truth.unwrap()[step.axis]),
                    reference: (0.0, 0.0),
                    last: (r.time_s, commanded(r, step.axis)),
                });
            }
            Entry::Experiment(StepEvent::End { .. }) => per_step.push(open.take().unwrap()),
            Entry::Control(r) => {
                if let Some(o) = &mut open {
                    let a = o.axis;
                    let (v, dx) = substepped(
                        o.reference.0,
                        o.last.1,
                        r.time_s - o.last.0,
                        acceleration(a),
                    );
                    o.reference = (v, o.reference.1 + dx);
                    o.last = (r.time_s, commanded(r, a));
                    let truth = r.truth.unwrap()[a] - o.base.1;
                    o.errors.push((truth - o.reference.1).abs());
                    o.ideal_errors.push((truth - (r.ideal[a] - o.base.0)).abs());
                }
                last_control = Some((**r).clone());
            }
            _ => {}
        }
    }
    assert_eq!(per_step.len(), 3);
    let table = report::table(&run.results);
    for o in &per_step {
        let cell = table
            .cells
            .iter()
            .find(|c| c.velocity == o.velocity && c.unit == o.axis.unit())
            .unwrap();
        let v = o.velocity;
        let (mae, sd) = mean_sd(&o.errors);
        assert_eq!(cell.samples, o.errors.len());
        assert!((cell.mae - mae).abs() < 1e-6, "{v}: {} vs {mae}", cell.mae);
        assert!((cell.sd - sd).abs() < 1e-6, "{v}: {} vs {sd}", cell.sd);
        let distance = if o.axis == Axis::Translation {
            20.0
        } else {
            45.0
        };
        assert!((cell.relative_error_pct - 100.0 * mae / distance).abs() < 1e-6);
        // The instant ideal: the axis trails it by v^2/2a while it moves.
        let ideal = mean_sd(&o.ideal_errors).0;
        assert!(
            (cell.ideal_mae - ideal).abs() < 1e-9,
            "{v}: {} vs {ideal}",
            cell.ideal_mae
        );
        let lag = v * v / (2.0 * acceleration(o.axis));
        assert!(
            cell.ideal_mae > 0.5 * lag && cell.ideal_mae < lag,
            "{v}: {}",
            cell.ideal_mae
        );
    }
    // The overall figure is the mean over the runs of each run's MAE.
    let runs: Vec<f64> = per_step
        .iter()
        .filter(|s| s.axis == Axis::Translation)
        .map(|s| mean_sd(&s.errors).0)
        .collect();
    let o = table
        .overall
        .iter()
        .find(|o| o.axis == "translation")
        .unwrap();
    assert!((o.mae - runs.iter().sum::<f64>() / 2.0).abs() < 1e-6);
    assert_eq!(o.runs, 2);

    // And against the headless protocol runner (`roboevi sim`): the same
    // figures to within a hundredth of a millimetre.
    let spec = roboevi::experiment::tracking::TrackingSpec {
        trans: Some(roboevi::experiment::tracking::Move {
            velocity: 10.0,
            distance: 20.0,
        }),
        rot: None,
    };
    let headless =
        roboevi::experiment::tracking::run(&config, config.drive.strategy, &spec, |_| {});
    let cell = table.cells.iter().find(|c| c.velocity == 10.0).unwrap();
    assert!(
        (cell.mae - headless.mae_mm).abs() < 0.01
            && (cell.ideal_mae - headless.ideal_mae_mm).abs() < 0.01,
        "experiment {} / {} mm, headless {} / {} mm",
        cell.mae,
        cell.ideal_mae,
        headless.mae_mm,
        headless.ideal_mae_mm
    );

    // The folder: table, samples, and a figure per axis as SVG and PNG with
    // a circle per handover.
    let written = report::write(&dir, &run.results, "simulator", &[]).unwrap();
    for f in ["table.md", "table.csv", "samples.csv"] {
        assert!(written.iter().any(|w| w == f), "{written:?}");
    }
    let md = std::fs::read_to_string(dir.join("table.md")).unwrap();
    assert!(
        md.contains(&format!(
            "| 10 | {:.2} +- {:.2} mm ({:.2}) |",
            cell.mae, cell.sd, cell.ideal_mae
        )),
        "{md}"
    );
    let csv = std::fs::read_to_string(dir.join("table.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 3);
    let stem = report::slug(&config.instruments[0].name);
    let svg = std::fs::read_to_string(dir.join(format!("{stem}-translation.svg"))).unwrap();
    let handovers: u64 = run
        .results
        .iter()
        .filter(|r| r.step.axis == Axis::Translation)
        .map(|r| r.samples.iter().filter(|s| s.handover).count() as u64)
        .sum();
    assert!(handovers > 0);
    // One circle per handover plus the legend's.
    assert_eq!(svg.matches("<circle").count() as u64, handovers + 1);
    let png = std::fs::read(dir.join(format!("{stem}-rotation.png"))).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_recording_exports_every_control_report_as_csv() {
    let dir = scratch("export");
    let config = Config::default();
    let (_, rec) = run_recorded(&dir, &short_protocol(&config));
    let out = dir.join("series.csv");
    let o = Command::new(env!("CARGO_BIN_EXE_roboevi"))
        .args([
            "export",
            rec.path.to_str().unwrap(),
            "--csv",
            out.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(&out).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    let controls: Vec<_> = rec.controls().collect();
    assert_eq!(rows.len(), controls.len());
    assert!(rows.len() > 1000);
    for (row, r) in rows.iter().zip(&controls) {
        assert_eq!(row.len(), header.len());
        let num = |name: &str| row[col(name)].parse::<f64>().unwrap();
        assert!((num("time_s") - r.time_s).abs() < 1e-5);
        assert!((num("depth_mm") - r.instrument.trans).abs() < 1e-5);
        assert!((num("true_angle_deg") - r.truth.unwrap().rot).abs() < 1e-5);
        let t = r.telemetry.unwrap();
        assert!((num("b_trans_mm") - t.carts.0[1].axes.trans.position).abs() < 1e-5);
        assert_eq!(row[col("a_grip")], t.carts.0[0].grip.label());
        assert_eq!(num("handovers") as u64, r.handovers);
    }
    assert!(
        String::from_utf8_lossy(&o.stdout).contains(&format!("{} rows", rows.len())),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn damaged_and_foreign_files_are_named_and_read_up_to_the_damage() {
    let dir = scratch("damage");
    let config = Config::default();
    let (_, rec) = run_recorded(&dir, &short_protocol(&config));
    let bytes = std::fs::read(&rec.path).unwrap();
    let whole = rec.controls().count();

    // Cut in the middle.
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let r = Recording::read(&cut).unwrap();
    let d = r.damage.clone().unwrap();
    assert!(
        d.contains("truncated inside the record at byte") && d.contains("cut.mcap"),
        "{d}"
    );
    let n = r.controls().count();
    assert!(n > whole / 3 && n < whole, "{n} of {whole}");
    // Export says so and writes what there is.
    let o = Command::new(env!("CARGO_BIN_EXE_roboevi"))
        .args(["export", cut.to_str().unwrap(), "--csv", "-"])
        .output()
        .unwrap();
    assert!(o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("warning:"));
    assert_eq!(String::from_utf8_lossy(&o.stdout).lines().count(), n + 1);

    // Garbage in the middle.
    let mut bad = bytes.clone();
    let at = bytes.len() / 2;
    bad[at..at + 64].fill(0);
    let garbled = dir.join("garbled.mcap");
    std::fs::write(&garbled, &bad).unwrap();
    let r = Recording::read(&garbled).unwrap();
    let d = r.damage.clone().unwrap();
    assert!(d.contains("damaged"), "{d}");
    assert!(r.controls().count() < whole);

    // Not a recording at all.
    let other = dir.join("notes.mcap");
    std::fs::write(&other, "time_s,depth_mm\n").unwrap();
    let e = Recording::read(&other).unwrap_err();
    assert!(e.contains("not a recording"), "{e}");
    let o = Command::new(env!("CARGO_BIN_EXE_roboevi"))
        .args(["export", other.to_str().unwrap(), "--csv", "-"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("is not a recording"));
    let e = Recording::read(&dir.join("missing.mcap")).unwrap_err();
    assert!(e.contains("cannot read the recording"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn tracking_through_the_binary_writes_the_report_folder_and_refuses_bad_runs() {
    let dir = scratch("binary");
    let out = dir.join("report");
    let bin = env!("CARGO_BIN_EXE_roboevi");
    let o = Command::new(bin)
        .args([
            "experiment",
            "tracking",
            "--trans-mm-s",
            "-15,15",
            "--distance-mm",
            "25",
            "--axes",
            "translation",
            "--instrument",
            "catheter 5.2 fr",
        ])
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        stdout.contains("| Velocity | Catheter 5.2 Fr |"),
        "{stdout}"
    );
    assert!(
        stdout.contains("| -15 |") && stdout.contains("| 15 |"),
        "{stdout}"
    );
    for f in [
        "recording.mcap",
        "table.md",
        "table.csv",
        "catheter-5-2-fr-translation.svg",
        "catheter-5-2-fr-translation.png",
    ] {
        assert!(out.join(f).exists(), "{f} missing");
    }
    assert!(!out.join("catheter-5-2-fr-rotation.svg").exists());
    // The same folder again: refused, nothing overwritten.
    let again = Command::new(bin)
        .args(["experiment", "tracking", "--axes", "translation", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(again.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&again.stderr).contains("is not empty"));
    for (args, says) in [
        (vec!["--trans-mm-s", "0"], "must be non-zero"),
        (vec!["--trans-mm-s", "-5"], "past where it was loaded"),
        (vec!["--instrument", "stent"], "no such instrument profile"),
        (vec!["--rot-deg-s", "x"], "is not a number"),
    ] {
        let o = Command::new(bin)
            .args(["experiment", "tracking"])
            .args(&args)
            .arg("--out")
            .arg(dir.join("never"))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(says), "{args:?}: {err}");
        assert!(!dir.join("never").exists(), "{args:?} created the folder");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A recording with any bytes changed or cut off reads without a panic: up
/// to the damage, or with a message that names it.
mod damage {
    use super::*;
    use proptest::prelude::*;

    fn recording() -> &'static Vec<u8> {
        static BYTES: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
        BYTES.get_or_init(|| {
            let dir = scratch("prop");
            let p = translation_steps(10.0, 5.0, 1);
            let (_, rec) = run_recorded(&dir, &p);
            let b = std::fs::read(&rec.path).unwrap();
            let _ = std::fs::remove_dir_all(&dir);
            b
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(200))]
        #[test]
        fn any_damage_is_read_up_to_or_named(
            flips in proptest::collection::vec((0.0..1.0f64, any::<u8>()), 0..6),
            keep in 0.0..1.0f64,
        ) {
            let mut b = recording().clone();
            for (at, byte) in flips {
                let i = ((b.len() - 1) as f64 * at) as usize;
                b[i] = byte;
            }
            b.truncate(((b.len() as f64) * keep) as usize);
            let path = std::env::temp_dir().join(format!(
                "roboevi-prop-{}-{:?}.mcap",
                std::process::id(),
                std::thread::current().id()
            ));
            std::fs::write(&path, &b).unwrap();
            match Recording::read(&path) {
                Ok(rec) => {
                    let whole = recording().len();
                    prop_assert!(rec.damage.is_some() || b.len() == whole);
                    prop_assert!(rec.controls().count() <= 1000);
                }
                Err(e) => prop_assert!(!e.is_empty()),
            }
            let _ = std::fs::remove_file(&path);
        }
    }
}
