//! `experiment analyze` against synthetic cameras made from a simulator
//! recording: the camera's clock, zero, noise, frame rate and coverage are
//! known, so the recovered offset and MAE can be checked against the truth
//! (the simulator's instrument, recorded with every control report).

use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal, Uniform};
use roboevi::config::Config;
use roboevi::experiment::analyze::{self, Analysis, Measurement};
use roboevi::experiment::{self, Protocol, StepEvent, report};
use roboevi::record::{Entry, Recording};
use roboevi::robot::Axis;
use std::path::PathBuf;
use std::process::Command;
use std::sync::OnceLock;

mod common;
use common::{run_recorded, run_recorded_with, scratch, translation_steps};

/// Console time minus camera time of every camera below, unless changed.
const OFFSET_S: f64 = -3.217;

/// +5, +10, +19 mm/s over 60 mm, then +20 deg/s over 60 deg, on the
/// simulator, recorded once for the whole file.
struct Fixture {
    run: experiment::Run,
    rec: Recording,
    dir: PathBuf,
    /// Console times of each translation step: (start, last tick).
    trans_steps: Vec<(f64, f64)>,
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let config = Config::default();
        let p = Protocol {
            trans_mm_s: vec![5.0, 10.0, 19.0],
            distance_mm: 60.0,
            rot_deg_s: vec![20.0],
            angle_deg: 60.0,
            repetitions: 1,
            instruments: vec![0],
        };
        p.check(&config).unwrap();
        let dir = scratch("analyze");
        let (run, rec) = run_recorded_with(&dir, &p, &config);
        let mut trans_steps = Vec::new();
        let mut open = None;
        let mut last = 0.0;
        for e in &rec.entries {
            match &e.entry {
                Entry::Experiment(StepEvent::Start { step }) if step.axis == Axis::Translation => {
                    open = Some(e.time_s)
                }
                Entry::Experiment(StepEvent::End { .. }) => {
                    if let Some(s) = open.take() {
                        trans_steps.push((s, last));
                    }
                }
                Entry::Control(r) => last = r.time_s,
                _ => {}
            }
        }
        assert_eq!(trans_steps.len(), 3);
        Fixture {
            run,
            rec,
            dir,
            trans_steps,
        }
    })
}

/// A camera: frames at its rate from a random phase, its own clock and
/// zero, Gaussian noise, over part of the run (console times).
#[derive(Clone, Debug)]
struct Camera {
    axis: Axis,
    rate_hz: f64,
    noise: f64,
    offset_s: f64,
    zero: f64,
    sign: f64,
    seed: u64,
    from_s: f64,
    to_s: f64,
    /// Console times without frames.
    gap: Option<(f64, f64)>,
}

impl Camera {
    fn new(rate_hz: f64, noise: f64, seed: u64) -> Camera {
        Camera {
            axis: Axis::Translation,
            rate_hz,
            noise,
            offset_s: OFFSET_S,
            zero: 41.5,
            sign: 1.0,
            seed,
            from_s: f64::NEG_INFINITY,
            to_s: f64::INFINITY,
            gap: None,
        }
    }

    /// (camera time, value) of every frame.
    fn frames(&self, rec: &Recording) -> Vec<(f64, f64)> {
        let truth: Vec<(f64, f64)> = rec
            .controls()
            .map(|r| (r.time_s, r.truth.unwrap()[self.axis]))
            .collect();
        let mut rng = StdRng::seed_from_u64(self.seed);
        let noise = Normal::new(0.0, self.noise).unwrap();
        let period = 1.0 / self.rate_hz;
        let phase = Uniform::new(0.0, period).unwrap().sample(&mut rng);
        let (t0, t1) = (truth[0].0, truth[truth.len() - 1].0);
        let mut out = Vec::new();
        let mut i = 0;
        let mut k = 0;
        loop {
            let t = t0 + phase + k as f64 * period;
            k += 1;
            if t >= t1 {
                break;
            }
            if t < self.from_s || t > self.to_s || self.gap.is_some_and(|(a, b)| t > a && t < b) {
                continue;
            }
            while truth[i + 1].0 < t {
                i += 1;
            }
            let ((ta, va), (tb, vb)) = (truth[i], truth[i + 1]);
            let v = va + (vb - va) * (t - ta) / (tb - ta);
            out.push((
                t - self.offset_s,
                self.sign * (v + self.zero) + noise.sample(&mut rng),
            ));
        }
        out
    }

    fn csv(&self, rec: &Recording) -> String {
        let column = match self.axis {
            Axis::Translation => "depth_mm",
            Axis::Rotation => "angle_deg",
        };
        let mut s = format!("# synthetic camera {self:?}\ntime_s,{column}\n");
        for (t, v) in self.frames(rec) {
            s.push_str(&format!("{t:.6},{v:.5}\n"));
        }
        s
    }

    fn analyze(&self) -> Result<Analysis, String> {
        let f = fixture();
        analyze::analyze(
            &Measurement::parse("camera.csv", &self.csv(&f.rec))?,
            &f.rec,
        )
    }
}

/// The truth's MAE per translation velocity (the simulator's instrument at
/// every control tick).
/// Against the acceleration-limited command and against the instant ideal.
fn true_mae() -> Vec<(f64, f64, f64)> {
    report::table(&fixture().run.results)
        .cells
        .iter()
        .filter(|c| c.axis == "translation")
        .map(|c| (c.velocity, c.mae, c.ideal_mae))
        .collect()
}

fn mae(a: &Analysis) -> Vec<(f64, f64, f64)> {
    report::table(&a.results)
        .cells
        .iter()
        .map(|c| (c.velocity, c.mae, c.ideal_mae))
        .collect()
}

/// The offset errors (s) over ten seeds.
fn offset_errors(rate_hz: f64, noise: f64) -> Vec<f64> {
    (0..10)
        .map(|seed| {
            Camera::new(rate_hz, noise, seed)
                .analyze()
                .unwrap()
                .offset_s
                - OFFSET_S
        })
        .collect()
}

#[test]
fn repeated_steps_align_on_the_whole_run_not_one_step_over() {
    // Three identical steps: one step's duration off, two of the three
    // match as well as at the true offset; only the true one explains them
    // all.
    let p = translation_steps(10.0, 20.0, 3);
    let dir = scratch("repeated");
    let (_, rec) = run_recorded(&dir, &p);
    for seed in 0..5 {
        let cam = Camera::new(30.0, 0.05, seed);
        let m = Measurement::parse("camera.csv", &cam.csv(&rec)).unwrap();
        let a = analyze::analyze(&m, &rec).unwrap();
        assert!(
            (a.offset_s - OFFSET_S).abs() < 0.005,
            "seed {seed}: offset {}",
            a.offset_s
        );
        assert_eq!(a.results.len(), 3, "{:?}", a.left_out);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn the_offset_is_found_within_2_ms_at_30_hz_and_5_ms_at_7_5_hz() {
    // (Hz, noise SD mm, limit s): the last, noise as large as the error at
    // +19 mm/s, is looser.
    for (rate, noise, limit_s) in [(30.0, 0.05, 0.002), (7.5, 0.05, 0.005), (30.0, 0.3, 0.005)] {
        let e = offset_errors(rate, noise);
        let abs: Vec<f64> = e.iter().map(|x| x.abs()).collect();
        eprintln!(
            "{rate} Hz, {noise} mm: offset error mean {:+.2} ms, mean |error| {:.2} ms, worst {:.2} ms",
            1e3 * mean(&e),
            1e3 * mean(&abs),
            1e3 * abs.iter().copied().fold(0.0, f64::max)
        );
        assert!(mean(&e).abs() <= limit_s, "{rate} Hz: {e:?}");
        assert!(mean(&abs) <= limit_s, "{rate} Hz: {e:?}");
    }
    // Without noise the offset is exact to a fraction of a millisecond.
    let a = Camera::new(30.0, 0.0, 3).analyze().unwrap();
    assert!((a.offset_s - OFFSET_S).abs() < 5e-4, "{}", a.offset_s);
}

#[test]
fn a_nearly_noiseless_camera_gives_the_true_mae_at_every_velocity() {
    let truth = true_mae();
    for rate in [30.0, 240.0] {
        let a = Camera::new(rate, 0.001, 7).analyze().unwrap();
        assert!(a.left_out.is_empty(), "{:?}", a.left_out);
        let got = mae(&a);
        assert_eq!(got.len(), truth.len());
        // The simulator's drive leaves no error against the command at the
        // axes' acceleration: the camera's is its noise's (0.001 mm of SD,
        // about 0.001 mm of MAE). Against the instant ideal it trails by
        // v^2/2a, which the camera must find too.
        for ((v, m, mi), (_, t, ti)) in got.iter().zip(&truth) {
            eprintln!(
                "{rate} Hz: {v:+} mm/s: MAE {m:.4} mm, truth {t:.4} mm; instant ideal {mi:.4}, truth {ti:.4} mm"
            );
            assert!(
                (m - t).abs() <= 0.1 * t + 0.002,
                "{rate} Hz, {v} mm/s: {m} against {t}"
            );
            assert!(
                *ti > 0.01 && (mi - ti).abs() <= 0.1 * ti,
                "{rate} Hz, {v} mm/s: {mi} against {ti}"
            );
        }
    }
}

#[test]
fn samples_are_the_camera_frames_of_each_step() {
    let f = fixture();
    let cam = Camera::new(7.5, 0.01, 11);
    let frames = cam.frames(&f.rec);
    let a = cam.analyze().unwrap();
    assert_eq!(a.results.len(), 3);
    for (r, &(start, end)) in a.results.iter().zip(&f.trans_steps) {
        let expected = frames
            .iter()
            .filter(|(t, _)| (start..=end).contains(&(t + OFFSET_S)))
            .count();
        assert_eq!(r.samples.len(), expected, "step {}", r.step.index);
    }
    let cells = report::table(&a.results).cells;
    assert!(
        cells.iter().all(|c| c.samples < 100),
        "7.5 Hz over at most 12.5 s: {cells:?}"
    );
}

#[test]
fn the_noise_is_estimated_and_an_unresolved_error_is_named() {
    let a = Camera::new(30.0, 0.3, 5).analyze().unwrap();
    assert!(
        (a.noise.sd - 0.3).abs() < 0.05,
        "noise SD {} for 0.3",
        a.noise.sd
    );
    // 0.3 mm of Gaussian noise by itself: 0.24 mm of MAE, and a little more
    // for the zero's own noise.
    let implied = a.noise.implied_mae();
    assert!((0.23..0.27).contains(&implied), "{implied}");
    let clean = Camera::new(30.0, 0.002, 5).analyze().unwrap();
    assert!(clean.noise.sd < 0.003, "{}", clean.noise.sd);

    // The binary warns where the noise alone is a third of the MAE or more.
    let f = fixture();
    let run = |cam: &Camera, what: &str| {
        let file = f.dir.join(format!("{what}.csv"));
        std::fs::write(&file, cam.csv(&f.rec)).unwrap();
        let out = f.dir.join(format!("{what}-report"));
        let o = Command::new(env!("CARGO_BIN_EXE_roboevi"))
            .args(["experiment", "analyze"])
            .arg(&f.rec.path)
            .arg("--measured")
            .arg(&file)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let md = std::fs::read_to_string(out.join("table.md")).unwrap();
        (String::from_utf8_lossy(&o.stdout).into_owned(), md)
    };
    let (noisy, md) = run(&Camera::new(30.0, 0.3, 5), "noisy");
    let sd: f64 = noisy
        .split("camera noise at rest ")
        .nth(1)
        .and_then(|t| t.split(' ').next())
        .and_then(|t| t.parse().ok())
        .unwrap_or_else(|| panic!("{noisy}"));
    assert!((sd - 0.3).abs() < 0.05, "{noisy}");
    assert!(
        noisy.contains("warning:") && noisy.contains("at +5 mm/s"),
        "{noisy}"
    );
    assert!(
        md.contains("at +5 mm/s") && md.contains("not resolved"),
        "{md}"
    );
    // The simulator's drive leaves no error against the command at the
    // axes' acceleration, so even a clean camera cannot resolve one, and
    // says so. An error three times what its noise gives is resolved.
    let (clean, _) = run(&Camera::new(30.0, 0.002, 5), "clean");
    assert!(
        clean.contains("warning:") && clean.contains("not resolved"),
        "{clean}"
    );
    let noise = Camera::new(30.0, 0.002, 5).analyze().unwrap().noise;
    assert!(!noise.hides(3.1 * noise.implied_mae()) && noise.hides(2.9 * noise.implied_mae()));
    assert!(
        clean.contains("3 of 3 translation steps, time offset -3.21")
            && clean.contains("(console time minus camera time)"),
        "{clean}"
    );
}

/// The translation steps' console times.
fn step(k: usize) -> (f64, f64) {
    fixture().trans_steps[k]
}

#[test]
fn a_camera_that_stops_early_is_aligned_and_its_last_step_refused() {
    for early_s in [0.05, 0.4] {
        let mut cam = Camera::new(30.0, 0.01, 2);
        cam.to_s = step(2).1 - early_s;
        let a = cam.analyze().unwrap();
        assert!(
            (a.offset_s - OFFSET_S).abs() < 0.002,
            "{early_s} s early: offset {}",
            a.offset_s
        );
        assert_eq!(a.results.len(), 2, "{early_s} s early");
        assert_eq!(a.left_out.len(), 1);
        assert!(
            a.left_out[0].starts_with("step 3 (")
                && a.left_out[0].contains("the measurement ends at"),
            "{:?}",
            a.left_out
        );
    }
}

#[test]
fn a_camera_that_starts_late_is_aligned_and_its_first_step_refused() {
    let mut cam = Camera::new(30.0, 0.01, 4);
    cam.from_s = step(0).0 + 0.005;
    let a = cam.analyze().unwrap();
    assert!((a.offset_s - OFFSET_S).abs() < 0.002, "{}", a.offset_s);
    assert_eq!(a.results.len(), 2);
    assert!(
        a.left_out[0].starts_with("step 1 (") && a.left_out[0].contains("starts at"),
        "{:?}",
        a.left_out
    );
    // The same camera far earlier on its own clock: the search spans it.
    let mut far = cam.clone();
    far.offset_s = 1000.0;
    let a = far.analyze().unwrap();
    assert!((a.offset_s - 1000.0).abs() < 0.002, "{}", a.offset_s);
}

#[test]
fn a_gap_in_the_frames_refuses_its_step() {
    let mut cam = Camera::new(30.0, 0.01, 6);
    let (s, _) = step(1);
    cam.gap = Some((s + 1.0, s + 2.0));
    let a = cam.analyze().unwrap();
    assert_eq!(a.results.len(), 2);
    assert!(
        a.left_out[0].starts_with("step 2 (") && a.left_out[0].contains("no frame for 1.0"),
        "{:?}",
        a.left_out
    );
}

#[test]
fn a_reversed_camera_is_named_as_such() {
    let mut cam = Camera::new(30.0, 0.01, 8);
    cam.sign = -1.0;
    let e = cam.analyze().unwrap_err();
    assert!(e.contains("only with its sign reversed"), "{e}");
}

#[test]
fn a_rotation_camera_goes_with_the_rotation_step() {
    let mut cam = Camera::new(30.0, 0.05, 9);
    cam.axis = Axis::Rotation;
    let a = cam.analyze().unwrap();
    assert_eq!(a.results.len(), 1);
    assert_eq!(a.results[0].step.axis, Axis::Rotation);
    assert!((a.offset_s - OFFSET_S).abs() < 0.005, "{}", a.offset_s);
}

#[test]
fn through_the_binary_a_partial_camera_needs_partial() {
    let f = fixture();
    let mut cam = Camera::new(30.0, 0.01, 10);
    cam.to_s = step(2).1 - 0.05;
    let file = f.dir.join("short.csv");
    std::fs::write(&file, cam.csv(&f.rec)).unwrap();
    let run = |extra: &[&str], out: &str| {
        Command::new(env!("CARGO_BIN_EXE_roboevi"))
            .args(["experiment", "analyze"])
            .arg(&f.rec.path)
            .arg("--measured")
            .arg(&file)
            .arg("--out")
            .arg(f.dir.join(out))
            .args(extra)
            .output()
            .unwrap()
    };
    let o = run(&[], "short-refused");
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("1 of the recording's 3 translation steps is not fully covered")
            && err.contains("step 3 (")
            && err.contains("camera time")
            && err.contains("--partial"),
        "{err}"
    );
    let o = run(&["--partial"], "short-partial");
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        out.contains("2 of 3 translation steps") && out.contains("left out (--partial): step 3 ("),
        "{out}"
    );
}

#[test]
fn bad_measurement_files_get_errors_that_name_the_problem() {
    let f = fixture();
    let good = Camera::new(240.0, 0.0, 1).csv(&f.rec);
    let lines: Vec<&str> = good.lines().collect();
    let parse = |text: &str| Measurement::parse("m.csv", text);
    let align = |text: &str| analyze::analyze(&parse(text)?, &f.rec).map(|_| ());

    // Unsorted: file lines 501 and 502 swapped; 502 is the first out of order.
    let mut swapped = lines.clone();
    swapped.swap(500, 501);
    let e = parse(&swapped.join("\n")).unwrap_err();
    assert!(
        e.contains("line 502") && e.contains("sorted by time"),
        "{e}"
    );
    // Repeated time.
    let mut repeated = lines.clone();
    repeated[600] = repeated[599];
    let e = parse(&repeated.join("\n")).unwrap_err();
    assert!(e.contains("line 601") && e.contains("not after"), "{e}");
    // Far too short: a fifth of the run.
    let mut partial = vec![lines[1]];
    partial.extend(&lines[lines.len() * 4 / 5..]);
    let e = align(&partial.join("\n")).unwrap_err();
    assert!(e.contains("partial") && e.contains("camera time"), "{e}");
    // Another run's motion: a ramp the recording never made.
    let ramp: String = std::iter::once(lines[1].to_string())
        .chain(
            (0..8000).map(|i| format!("{},{}", i as f64 / 240.0, (i as f64 / 40.0).sin() * 30.0)),
        )
        .collect::<Vec<_>>()
        .join("\n");
    let e = align(&ramp).unwrap_err();
    assert!(e.contains("does not match the recording"), "{e}");
    // A header without units, a cell that is not a number, a cut line, too
    // few lines.
    let e = parse("t,pos\n0,1\n").unwrap_err();
    assert!(e.contains("no time column"), "{e}");
    let e = parse("time_s,pos\n0,1\n").unwrap_err();
    assert!(e.contains("depth_mm"), "{e}");
    let mut nan = lines.clone();
    nan[10] = "0.5,NaN";
    let e = parse(&nan.join("\n")).unwrap_err();
    assert!(
        e.contains("line 11") && e.contains("\"NaN\" is not a number"),
        "{e}"
    );
    let mut short = lines[..40].to_vec();
    short.push("9999");
    let e = parse(&short.join("\n")).unwrap_err();
    assert!(e.contains("line 41 has 1 fields"), "{e}");
    let e = parse("time_s,depth_mm\n0,1\n").unwrap_err();
    assert!(e.contains("1 measurement; at least 10"), "{e}");
    // Through the binary: exit 2 and the message.
    let file = f.dir.join("unsorted.csv");
    std::fs::write(&file, swapped.join("\n")).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_roboevi"))
        .args(["experiment", "analyze"])
        .arg(&f.rec.path)
        .arg("--measured")
        .arg(&file)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("unsorted.csv: line 502"), "{err}");
}
