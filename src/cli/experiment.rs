//! The `export` and `experiment` subcommands.

use super::{AnalyzeArgs, AxesChoice, CliError, ExportArgs, TrackingArgs, TrialsArgs};
use crate::config::Config;
use crate::console::trial::TrialKind;
use crate::control::{Clock, ControlLoop};
use crate::experiment::trials::{self as trial, trial_results};
use crate::experiment::{Pace, Progress, Protocol, Step, Truth, analyze, report};
use crate::record::{self, Entry, Recorder, Recording, SessionInfo};
use std::io::{BufRead, IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

fn io(e: std::io::Error) -> CliError {
    CliError::Runtime(format!("cannot write the output: {e}"))
}

/// The trial events of a recording, read as a stream (a session of any
/// length in the memory of one chunk); damage is told on stderr and the
/// rest is used.
pub fn read_trials(path: &Path) -> Result<Recording, CliError> {
    let mut stream = record::Stream::open(path).map_err(CliError::Runtime)?;
    let entries = stream
        .by_ref()
        .filter(|s| matches!(s.entry, Entry::Trial(_)))
        .collect();
    let damage = stream.damage();
    if let Some(d) = &damage {
        eprintln!("roboevi: warning: {d}");
    }
    Ok(Recording {
        path: path.to_path_buf(),
        session: stream.session.clone(),
        entries,
        damage,
    })
}

pub fn export(args: &ExportArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let mut stream = record::Stream::open(&args.file).map_err(CliError::Runtime)?;
    let rows = if args.csv.as_os_str() == "-" {
        let mut w = std::io::BufWriter::new(out);
        record::export::csv(&mut stream, &mut w).map_err(io)?.0
    } else {
        let f = std::fs::File::create(&args.csv)
            .map_err(|e| CliError::Runtime(format!("cannot create {}: {e}", args.csv.display())))?;
        let mut w = std::io::BufWriter::new(f);
        let (n, last_s) = record::export::csv(&mut stream, &mut w)
            .map_err(|e| CliError::Runtime(format!("cannot write {}: {e}", args.csv.display())))?;
        writeln!(
            out,
            "{} rows ({:.2} s) written to {}",
            n,
            last_s,
            args.csv.display()
        )
        .map_err(io)?;
        n
    };
    // Known once the whole file is read.
    if let Some(d) = stream.damage() {
        eprintln!("roboevi: warning: {d}");
    }
    if rows == 0 {
        eprintln!("roboevi: warning: the recording holds no control reports");
    }
    Ok(())
}

/// A report folder that does not exist yet, or is empty.
fn report_dir(given: &Option<PathBuf>, prefix: &str) -> Result<PathBuf, CliError> {
    let dir = given.clone().unwrap_or_else(|| {
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64());
        PathBuf::from(format!(
            "{prefix}-{}",
            record::utc_stamp(now).replace(':', "-")
        ))
    });
    if let Ok(mut entries) = std::fs::read_dir(&dir) {
        if entries.next().is_some() {
            return Err(CliError::Usage(format!(
                "{} exists and is not empty: choose another --out",
                dir.display()
            )));
        }
    } else if dir.exists() {
        return Err(CliError::Usage(format!(
            "{} exists and is not a folder: choose another --out",
            dir.display()
        )));
    }
    std::fs::create_dir_all(&dir)
        .map_err(|e| CliError::Runtime(format!("cannot create {}: {e}", dir.display())))?;
    Ok(dir)
}

static INTERRUPT: AtomicBool = AtomicBool::new(false);

/// `"Guidewire ...", "Catheter ..."`, for messages.
fn instrument_names(config: &Config) -> String {
    config
        .instruments
        .iter()
        .map(|i| format!("{:?}", i.name))
        .collect::<Vec<_>>()
        .join(", ")
}

fn protocol(config: &Config, args: &TrackingArgs) -> Result<Protocol, CliError> {
    let mut p = Protocol::paper(config);
    if !args.trans_mm_s.is_empty() {
        p.trans_mm_s = args.trans_mm_s.clone();
    }
    if !args.rot_deg_s.is_empty() {
        p.rot_deg_s = args.rot_deg_s.clone();
    }
    match args.axes {
        AxesChoice::Both => {}
        AxesChoice::Translation => p.rot_deg_s.clear(),
        AxesChoice::Rotation => p.trans_mm_s.clear(),
    }
    p.distance_mm = args.distance_mm;
    p.angle_deg = args.angle_deg;
    p.repetitions = args.repetitions;
    if !args.instrument.is_empty() {
        p.instruments = args
            .instrument
            .iter()
            .map(|name| {
                // The whole name, or the start of just one.
                let lower = name.to_lowercase();
                let exact = config
                    .instruments
                    .iter()
                    .position(|i| i.name.to_lowercase() == lower);
                let starts: Vec<usize> = (0..config.instruments.len())
                    .filter(|&i| config.instruments[i].name.to_lowercase().starts_with(&lower))
                    .collect();
                exact
                    .or(if starts.len() == 1 { Some(starts[0]) } else { None })
                    .ok_or_else(|| {
                        CliError::Usage(format!(
                            "--instrument {name:?}: no such instrument profile; the configuration has {}",
                            instrument_names(config)
                        ))
                    })
            })
            .collect::<Result<_, _>>()?;
    }
    p.check(config).map_err(CliError::Usage)?;
    Ok(p)
}

fn clock_text(s: f64) -> String {
    let s = s.max(0.0).round() as u64;
    if s >= 3600 {
        format!("{}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
    } else {
        format!("{}:{:02}", s / 60, s % 60)
    }
}

/// Progress on stderr: an `indicatif` bar on a terminal, one line per step
/// otherwise. Drawn by a thread of its own: a terminal that stops taking
/// output (Ctrl-S, a stalled SSH link) never holds up the run's control
/// steps; updates it cannot take are dropped, the newest kept.
struct StderrProgress {
    tty: bool,
    last_step: Option<u32>,
    updates: Option<std::sync::mpsc::SyncSender<(f64, String)>>,
    writer: Option<std::thread::JoinHandle<()>>,
}

impl StderrProgress {
    fn new() -> Self {
        let tty = std::io::stderr().is_terminal();
        let (tx, rx) = std::sync::mpsc::sync_channel::<(f64, String)>(64);
        let writer = std::thread::Builder::new()
            .name("progress".into())
            .spawn(move || {
                if !tty {
                    for (_, line) in rx {
                        eprintln!("{line}");
                    }
                    return;
                }
                let bar = indicatif::ProgressBar::new(1000).with_style(
                    indicatif::ProgressStyle::with_template(
                        "{wide_msg} [{bar:30}] {percent:>3}% {elapsed_precise}",
                    )
                    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
                );
                for (fraction, line) in rx {
                    bar.set_position((fraction.clamp(0.0, 1.0) * 1000.0) as u64);
                    bar.set_message(line);
                }
                bar.finish();
            })
            .ok();
        StderrProgress {
            tty,
            last_step: None,
            updates: Some(tx),
            writer,
        }
    }

    /// Waits until every update taken has been drawn (the run is over).
    fn finish(&mut self) {
        self.updates = None;
        if let Some(w) = self.writer.take() {
            let _ = w.join();
        }
    }
}

impl Progress for StderrProgress {
    fn step(&mut self, step: &Step, of: usize, fraction: f64, left_s: f64) {
        let line = format!(
            "step {}/{of}: {} (run {}), {:5.1} % done, {} left",
            step.index + 1,
            step.label(),
            step.repetition,
            100.0 * fraction,
            clock_text(left_s)
        );
        if self.tty || self.last_step != Some(step.index) {
            if let Some(tx) = &self.updates {
                // Never waits: a full queue means the terminal is not reading.
                let _ = tx.try_send((fraction, line));
            }
        }
        self.last_step = Some(step.index);
    }
}

/// The operator confirms on the terminal before a real robot moves.
fn confirm_real_run(port: &str, p: &Protocol, config: &Config) -> Result<(), CliError> {
    if !std::io::stdin().is_terminal() || !std::io::stderr().is_terminal() {
        return Err(CliError::Usage(
            "a tracking run on a real robot needs an operator at a terminal to confirm it".into(),
        ));
    }
    let steps = p.steps(config);
    let vmax_t = p.trans_mm_s.iter().map(|v| v.abs()).fold(0.0, f64::max);
    let vmax_r = p.rot_deg_s.iter().map(|v| v.abs()).fold(0.0, f64::max);
    eprintln!("roboevi: tracking run on the REAL ROBOT at {port}:");
    eprintln!(
        "  {} steps, {} in all; up to {vmax_t} mm/s over {} mm and {vmax_r} deg/s over {} deg per step",
        steps.len(),
        clock_text(p.duration_s(config)),
        p.distance_mm,
        p.angle_deg
    );
    eprintln!(
        "  the instrument moves {} mm in and out in turn: load it with that much free travel",
        p.distance_mm
    );
    eprintln!("  Ctrl-C stops the robot (grips kept) and writes the report of the steps done.");
    eprint!("Type yes to start: ");
    let mut answer = String::new();
    std::io::stdin()
        .lock()
        .read_line(&mut answer)
        .map_err(|e| CliError::Runtime(format!("cannot read the answer: {e}")))?;
    if answer.trim() != "yes" {
        return Err(CliError::Usage(
            "not confirmed: the robot did not move".into(),
        ));
    }
    Ok(())
}

pub fn tracking(
    config: &Config,
    args: &TrackingArgs,
    port: Option<(String, u32)>,
    out: &mut dyn Write,
) -> Result<(), CliError> {
    let p = protocol(config, args)?;
    let steps = p.steps(config);
    let clock = Clock::start();
    let (mut link, truth, pace): (Option<Box<dyn crate::link::Link>>, Truth, Pace) = match &port {
        None => (None, Truth::Simulator, Pace::Virtual),
        Some((path, baud)) => {
            if p.instruments.len() > 1 {
                return Err(CliError::Usage(format!(
                    "a run on the real robot uses the one instrument loaded: pass --instrument with its name ({})",
                    instrument_names(config)
                )));
            }
            confirm_real_run(path, &p, config)?;
            let link = crate::link::serial::SerialLink::connect(path, *baud, config, clock)
                .map_err(CliError::Runtime)?;
            (Some(Box::new(link)), Truth::Estimate, Pace::RealTime(clock))
        }
    };
    let dir = report_dir(&args.out, "tracking")?;
    let link_name = match &port {
        None => "simulator".to_string(),
        Some((path, _)) => format!("serial {path}"),
    };
    // The simulator gets a fresh robot per instrument, as if exchanged; the
    // real robot keeps its one link.
    let mut make_control = |_instrument: usize| -> Result<ControlLoop, String> {
        let l: Box<dyn crate::link::Link> = match link.take() {
            Some(l) => l,
            None if port.is_none() => Box::new(crate::link::SimLink::new(config)),
            None => return Err("the serial link is in use".into()),
        };
        Ok(ControlLoop::new(config, l))
    };
    let info = SessionInfo::new("experiment tracking", config, &link_name);
    let recorder =
        Recorder::create(&dir.join("recording.mcap"), &info).map_err(CliError::Runtime)?;
    // In simulated time reports come faster than real time: wait for the
    // disk. A real robot's run is paced by its clock like the console.
    let mut recorder = if port.is_none() {
        recorder.lossless()
    } else {
        recorder
    };
    // Ctrl-C asks the run to stop; the run brings the robot to rest.
    let _ = ctrlc::set_handler(|| INTERRUPT.store(true, Ordering::SeqCst));
    INTERRUPT.store(false, Ordering::SeqCst);
    let mut progress = StderrProgress::new();
    let run = crate::experiment::run(
        &mut make_control,
        &steps,
        truth,
        pace,
        Some(&mut recorder),
        &INTERRUPT,
        &mut progress,
    );
    progress.finish();
    let dropped = recorder.dropped;
    recorder.close().map_err(CliError::Runtime)?;
    if dropped > 0 {
        eprintln!("roboevi: warning: {dropped} messages could not be recorded");
    }
    let source = match truth {
        Truth::Simulator => "simulator: the simulated instrument's true position".to_string(),
        Truth::Estimate => "the console's estimate from the clamped carts; for the truth, measure externally and run `roboevi experiment analyze`".to_string(),
    };
    let written = report::write(&dir, &run.results, &source, &[]).map_err(CliError::Runtime)?;
    let table = report::table(&run.results);
    writeln!(out, "{}", table.markdown(&source)).map_err(io)?;
    writeln!(
        out,
        "report in {}: recording.mcap, {}",
        dir.display(),
        written.join(", ")
    )
    .map_err(io)?;
    for problem in &run.problems {
        eprintln!("roboevi: {problem}");
    }
    if run.interrupted {
        return Err(CliError::Interrupted(format!(
            "interrupted after {} of {} steps: the robot was brought to rest with its grips as they were; the report covers the steps done",
            run.results.len(),
            steps.len()
        )));
    }
    if run.results.len() < steps.len() {
        return Err(CliError::Runtime(format!(
            "the run stopped after {} of {} steps (see above); the report covers the steps done",
            run.results.len(),
            steps.len()
        )));
    }
    Ok(())
}

pub fn analyze(args: &AnalyzeArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let mut stream = record::Stream::open(&args.recording).map_err(CliError::Runtime)?;
    let acceleration = analyze::recorded_acceleration(&stream.session).map_err(CliError::Usage)?;
    let steps = analyze::Steps::of(stream.by_ref(), acceleration);
    if let Some(d) = stream.damage() {
        eprintln!("roboevi: warning: {d}");
    }
    let mut results = Vec::new();
    let mut notes = Vec::new();
    let mut noise = Vec::new();
    let mut axes_seen = Vec::new();
    for path in &args.measured {
        let m = analyze::Measurement::read(path).map_err(CliError::Usage)?;
        if axes_seen.contains(&m.axis) {
            return Err(CliError::Usage(format!(
                "{}: a second {} measurement; give one file per axis",
                path.display(),
                m.axis.name()
            )));
        }
        axes_seen.push(m.axis);
        let a = analyze::analyze_steps(&m, &steps).map_err(CliError::Usage)?;
        let (axis, unit) = (m.axis.name(), m.axis.unit());
        if !a.left_out.is_empty() && (!args.partial || a.results.is_empty()) {
            return Err(CliError::Usage(format!(
                "{}: time offset {:+.3} s (console time minus camera time), but {} of the recording's {} {axis} steps {} not fully covered by the measurement (each needs its {:.1} s rest before it, its motion and its settling): {}; {}",
                path.display(),
                a.offset_s,
                a.left_out.len(),
                a.steps_recorded,
                if a.left_out.len() == 1 { "is" } else { "are" },
                analyze::REST_FROM_S,
                a.left_out.join("; "),
                if a.results.is_empty() {
                    "measure the whole run"
                } else {
                    "measure the whole run, or give --partial to analyse the other steps"
                }
            )));
        }
        notes.push(format!(
            "{}: {} of {} {axis} steps, time offset {:+.3} s (console time minus camera time), RMS difference from the console's estimate {:.3} {unit} over {} frames",
            path.display(),
            a.results.len(),
            a.steps_recorded,
            a.offset_s,
            a.rms,
            a.frames
        ));
        for l in &a.left_out {
            notes.push(format!("{}: left out (--partial): {l}", path.display()));
        }
        notes.push(format!(
            "{}: camera noise at rest {:.3} {unit} SD ({} frames before {} steps): by itself it gives an MAE of about {:.3} {unit}",
            path.display(),
            a.noise.sd,
            a.noise.frames,
            a.noise.steps,
            a.noise.implied_mae()
        ));
        noise.push((m.axis, path.display().to_string(), a.noise));
        results.extend(a.results);
    }
    results.sort_by_key(|r| r.step.index);
    let table = report::table(&results);
    for c in &table.cells {
        for (axis, name, n) in &noise {
            if report::axis_key(*axis) == c.axis && n.hides(c.mae) {
                notes.push(format!(
                    "warning: {name}: at {:+} {}/s ({}) the measured MAE of {:.3} {} is less than 3 times what the camera's noise gives by itself ({:.3} {}): the tracking error there is not resolved by this measurement",
                    c.velocity,
                    c.unit,
                    c.instrument,
                    c.mae,
                    c.unit,
                    n.implied_mae(),
                    c.unit
                ));
            }
        }
    }
    let dir = report_dir(&args.out, "analysis")?;
    let source = format!(
        "external measurement ({})",
        args.measured
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    );
    let written = report::write(&dir, &results, &source, &notes).map_err(CliError::Runtime)?;
    for n in notes {
        writeln!(out, "{n}").map_err(io)?;
    }
    writeln!(out, "{}", table.markdown(&source)).map_err(io)?;
    writeln!(out, "report in {}: {}", dir.display(), written.join(", ")).map_err(io)
}

pub fn trials(args: &TrialsArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let mut results = Vec::new();
    let mut unfinished = 0;
    for path in &args.sessions {
        let rec = read_trials(path)?;
        let started = rec
            .entries
            .iter()
            .filter(|e| {
                matches!(
                    &e.entry,
                    Entry::Trial(t) if matches!(t.kind, TrialKind::Started { .. })
                )
            })
            .count();
        let r = trial_results(&rec);
        unfinished += started - r.len();
        results.extend(r);
    }
    if results.is_empty() {
        return Err(CliError::Usage(format!(
            "no finished trial in {} session(s): start one in the console with the trial key (t)",
            args.sessions.len()
        )));
    }
    if unfinished > 0 {
        eprintln!(
            "roboevi: warning: {unfinished} trial(s) never ended (the session closed first); not counted"
        );
    }
    if let Some(path) = &args.csv {
        let mut w = report::csv_text();
        let _ = w.write_record([
            "session",
            "number",
            "target",
            "method",
            "outcome",
            "duration_s",
            "branch_insertions",
        ]);
        for r in &results {
            let _ = w.write_record([
                r.session.clone(),
                r.number.to_string(),
                r.target.clone(),
                r.method.as_str().to_string(),
                format!("{:?}", r.outcome),
                format!("{:.2}", r.duration_s),
                r.branch_insertions.to_string(),
            ]);
        }
        let s = report::csv_string(w);
        std::fs::write(path, s)
            .map_err(|e| CliError::Runtime(format!("cannot write {}: {e}", path.display())))?;
    }
    let summary = trial::summarise(&results);
    if args.json {
        let v = serde_json::json!({"trials": results, "summary": summary});
        return writeln!(
            out,
            "{}",
            serde_json::to_string_pretty(&v).unwrap_or_default()
        )
        .map_err(io);
    }
    writeln!(
        out,
        "| Target | Method | Trials | Success | Time to target [s] | Branch insertions |\n|---|---|---:|---:|---:|---:|"
    )
    .map_err(io)?;
    for s in &summary {
        let time = match (s.mean_time_s, s.sd_time_s) {
            (Some(m), Some(sd)) => format!("{m:.1} +- {sd:.1}"),
            (Some(m), None) => format!("{m:.1}"),
            _ => "-".into(),
        };
        writeln!(
            out,
            "| {} | {} | {} | {}/{} ({:.0} %) | {} | {} ({:.1} per trial) |",
            s.target,
            s.method.as_str(),
            s.trials,
            s.successes,
            s.trials,
            s.success_rate_pct,
            time,
            s.branch_insertions,
            s.mean_branch_insertions
        )
        .map_err(io)?;
    }
    Ok(())
}

/// The soak's progress on stderr: a bar on a terminal, nothing otherwise
/// (indicatif hides itself when stderr is not a terminal).
pub fn soak_progress(total_s: f64) -> impl FnMut(f64) {
    let bar = indicatif::ProgressBar::new(total_s.ceil() as u64).with_style(
        indicatif::ProgressStyle::with_template(
            "soak: {pos}/{len} simulated s [{bar:30}] {elapsed_precise}, {eta} to go",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    move |done_s| {
        bar.set_position(done_s as u64);
        if done_s >= total_s {
            bar.finish_and_clear();
        }
    }
}

/// A run's progress (0 to 1) on stderr: a bar on a terminal, nothing
/// otherwise.
pub fn fraction_progress(what: &'static str) -> impl FnMut(f64) {
    let bar = indicatif::ProgressBar::new(1000).with_style(
        indicatif::ProgressStyle::with_template(&format!(
            "{what}: [{{bar:30}}] {{percent:>3}}% {{elapsed_precise}}, {{eta}} to go"
        ))
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    move |f| {
        bar.set_position((f.clamp(0.0, 1.0) * 1000.0) as u64);
        if f >= 1.0 {
            bar.finish_and_clear();
        }
    }
}
