//! The tracking report: the paper's Table 1 (mean absolute error +- SD per
//! velocity and instrument), the overall MAE per axis, the relative error,
//! as Markdown and CSV, and the figures.

use super::trials::sample_sd;
use super::{StepResult, plot};
use crate::robot::Axis;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::Path;

/// One cell of the table: a velocity and an instrument, over its
/// repetitions.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Cell {
    pub axis: &'static str,
    pub unit: &'static str,
    pub velocity: f64,
    pub instrument: String,
    pub runs: usize,
    pub samples: usize,
    /// Mean of the absolute error over every sample of the runs, against
    /// the acceleration-limited command.
    pub mae: f64,
    /// Its (sample) standard deviation.
    pub sd: f64,
    pub max_error: f64,
    /// MAE over the distance, percent.
    pub relative_error_pct: f64,
    /// The same mean against the paper's instant ideal.
    pub ideal_mae: f64,
    pub handovers: u64,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Overall {
    pub axis: &'static str,
    pub unit: &'static str,
    pub runs: usize,
    /// Mean and SD over the runs of each run's MAE.
    pub mae: f64,
    pub sd: f64,
    /// Mean and SD over the runs of each run's relative error.
    pub relative_error_pct: f64,
    pub relative_error_sd_pct: f64,
    /// Mean over the runs of each run's MAE against the paper's instant
    /// ideal.
    pub ideal_mae: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Table {
    pub cells: Vec<Cell>,
    pub overall: Vec<Overall>,
    pub instruments: Vec<String>,
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        0.0
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

pub fn axis_key(a: Axis) -> &'static str {
    match a {
        Axis::Translation => "translation",
        Axis::Rotation => "rotation",
    }
}

/// Builds the table from the steps' results.
pub fn table(results: &[StepResult]) -> Table {
    let mut instruments: Vec<String> = Vec::new();
    for r in results {
        if !instruments.contains(&r.step.instrument) {
            instruments.push(r.step.instrument.clone());
        }
    }
    let mut cells = Vec::new();
    let mut overall = Vec::new();
    for axis in Axis::ALL {
        let mut velocities: Vec<f64> = results
            .iter()
            .filter(|r| r.step.axis == axis)
            .map(|r| r.step.velocity)
            .collect();
        velocities.sort_by(f64::total_cmp);
        velocities.dedup();
        for &v in &velocities {
            for inst in &instruments {
                let runs: Vec<&StepResult> = results
                    .iter()
                    .filter(|r| {
                        r.step.axis == axis && r.step.velocity == v && &r.step.instrument == inst
                    })
                    .collect();
                if runs.is_empty() {
                    continue;
                }
                let errors: Vec<f64> = runs.iter().flat_map(|r| r.abs_errors()).collect();
                let mae = mean(&errors);
                let distance = runs[0].step.distance;
                cells.push(Cell {
                    axis: axis_key(axis),
                    unit: axis.unit(),
                    velocity: v,
                    instrument: inst.clone(),
                    runs: runs.len(),
                    samples: errors.len(),
                    mae,
                    sd: sample_sd(&errors).unwrap_or(0.0),
                    max_error: errors.iter().copied().fold(0.0, f64::max),
                    relative_error_pct: 100.0 * mae / distance,
                    ideal_mae: mean(
                        &runs
                            .iter()
                            .flat_map(|r| r.ideal_abs_errors())
                            .collect::<Vec<f64>>(),
                    ),
                    handovers: runs.iter().map(|r| r.handovers).sum(),
                });
            }
        }
        let runs: Vec<&StepResult> = results.iter().filter(|r| r.step.axis == axis).collect();
        if runs.is_empty() {
            continue;
        }
        // Both figures one way, as the paper's "across all runs": each
        // run's own MAE (and relative error), then their mean and SD over
        // the runs.
        let maes: Vec<f64> = runs
            .iter()
            .map(|r| mean(&r.abs_errors().collect::<Vec<f64>>()))
            .collect();
        let relative: Vec<f64> = runs
            .iter()
            .zip(&maes)
            .map(|(r, mae)| 100.0 * mae / r.step.distance)
            .collect();
        overall.push(Overall {
            axis: axis_key(axis),
            unit: axis.unit(),
            runs: runs.len(),
            mae: mean(&maes),
            sd: sample_sd(&maes).unwrap_or(0.0),
            relative_error_pct: mean(&relative),
            relative_error_sd_pct: sample_sd(&relative).unwrap_or(0.0),
            ideal_mae: mean(
                &runs
                    .iter()
                    .map(|r| mean(&r.ideal_abs_errors().collect::<Vec<f64>>()))
                    .collect::<Vec<f64>>(),
            ),
        });
    }
    Table {
        cells,
        overall,
        instruments,
    }
}

impl Table {
    /// Table 1 as Markdown: a row per velocity, a column per instrument.
    pub fn markdown(&self, source: &str) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "Mean absolute tracking error +- SD against the command at each axis's acceleration ({source}); in brackets, against the paper's instant ideal\n"
        );
        let mut head = "| Velocity |".to_string();
        let mut rule = "|---:|".to_string();
        for i in &self.instruments {
            let _ = write!(head, " {i} |");
            rule.push_str("---:|");
        }
        for axis in Axis::ALL {
            let key = axis_key(axis);
            let cells: Vec<&Cell> = self.cells.iter().filter(|c| c.axis == key).collect();
            if cells.is_empty() {
                continue;
            }
            let _ = writeln!(s, "**{}** [{}/s]\n", capitalised(key), axis.unit());
            let _ = writeln!(s, "{head}\n{rule}");
            let mut velocities: Vec<f64> = cells.iter().map(|c| c.velocity).collect();
            velocities.dedup();
            for v in velocities {
                let mut row = format!("| {v} |");
                for i in &self.instruments {
                    match cells.iter().find(|c| c.velocity == v && &c.instrument == i) {
                        Some(c) => {
                            let _ = write!(
                                row,
                                " {:.2} +- {:.2} {} ({:.2}) |",
                                c.mae, c.sd, c.unit, c.ideal_mae
                            );
                        }
                        None => row.push_str(" - |"),
                    }
                }
                let _ = writeln!(s, "{row}");
            }
            s.push('\n');
        }
        for o in &self.overall {
            let _ = writeln!(
                s,
                "Overall {} (mean +- SD over {} runs of each run's figure): MAE {:.2} +- {:.2} {}; relative error {:.2} +- {:.2} %; against the instant ideal (the paper's): MAE {:.2} {}",
                o.axis,
                o.runs,
                o.mae,
                o.sd,
                o.unit,
                o.relative_error_pct,
                o.relative_error_sd_pct,
                o.ideal_mae,
                o.unit
            );
            s.push('\n');
        }
        s
    }

    pub fn csv(&self) -> String {
        let mut w = csv_text();
        let _ = w.write_record([
            "axis",
            "unit",
            "velocity",
            "instrument",
            "runs",
            "samples",
            "mae",
            "sd",
            "max_error",
            "relative_error_pct",
            "ideal_mae",
            "handovers",
        ]);
        for c in &self.cells {
            let _ = w.write_record([
                c.axis.to_string(),
                c.unit.to_string(),
                c.velocity.to_string(),
                c.instrument.clone(),
                c.runs.to_string(),
                c.samples.to_string(),
                format!("{:.4}", c.mae),
                format!("{:.4}", c.sd),
                format!("{:.4}", c.max_error),
                format!("{:.4}", c.relative_error_pct),
                format!("{:.4}", c.ideal_mae),
                c.handovers.to_string(),
            ]);
        }
        csv_string(w)
    }
}

fn capitalised(s: &str) -> String {
    let mut c = s.chars();
    c.next()
        .map(|f| f.to_uppercase().collect::<String>() + c.as_str())
        .unwrap_or_default()
}

/// A CSV writer into memory (the `csv` crate quotes what must be quoted).
pub fn csv_text() -> csv::Writer<Vec<u8>> {
    csv::Writer::from_writer(Vec::new())
}

/// What a `csv_text` writer wrote.
pub fn csv_string(w: csv::Writer<Vec<u8>>) -> String {
    w.into_inner()
        .map(|b| String::from_utf8_lossy(&b).into_owned())
        .unwrap_or_default()
}

/// Writes table.md, table.csv, the per-step samples and one figure per
/// instrument and axis (SVG and PNG) into `dir`; `notes` follow the table
/// in table.md. Returns the files written.
pub fn write(
    dir: &Path,
    results: &[StepResult],
    source: &str,
    notes: &[String],
) -> Result<Vec<String>, String> {
    std::fs::create_dir_all(dir)
        .map_err(|e| format!("cannot create the report folder {}: {e}", dir.display()))?;
    let t = table(results);
    let mut written = Vec::new();
    let mut put = |name: &str, bytes: &[u8]| -> Result<(), String> {
        let p = dir.join(name);
        std::fs::write(&p, bytes).map_err(|e| format!("cannot write {}: {e}", p.display()))?;
        written.push(name.to_string());
        Ok(())
    };
    let mut md = t.markdown(source);
    if !notes.is_empty() {
        md.push_str("Notes:\n\n");
        for n in notes {
            let _ = writeln!(md, "- {n}");
        }
    }
    put("table.md", md.as_bytes())?;
    put("table.csv", t.csv().as_bytes())?;
    let mut samples = csv_text();
    let _ = samples.write_record([
        "step",
        "instrument",
        "axis",
        "velocity",
        "repetition",
        "t_s",
        "ideal",
        "reference",
        "measured",
        "abs_error",
        "handover",
    ]);
    for r in results {
        for s in &r.samples {
            let _ = samples.write_record([
                r.step.index.to_string(),
                r.step.instrument.clone(),
                axis_key(r.step.axis).to_string(),
                r.step.velocity.to_string(),
                r.step.repetition.to_string(),
                format!("{:.4}", s.t_s),
                format!("{:.5}", s.ideal),
                format!("{:.5}", s.reference),
                format!("{:.5}", s.measured),
                format!("{:.5}", (s.measured - s.reference).abs()),
                u8::from(s.handover).to_string(),
            ]);
        }
    }
    let samples = csv_string(samples);
    put("samples.csv", samples.as_bytes())?;
    for inst in &t.instruments {
        for axis in Axis::ALL {
            let runs: Vec<&StepResult> = results
                .iter()
                .filter(|r| &r.step.instrument == inst && r.step.axis == axis)
                .collect();
            if runs.is_empty() {
                continue;
            }
            let stem = format!("{}-{}", slug(inst), axis_key(axis));
            let svg = plot::figure(inst, axis, &runs, source);
            put(&format!("{stem}.svg"), svg.as_bytes())?;
            let png = plot::png(&svg)?;
            put(&format!("{stem}.png"), &png)?;
        }
    }
    Ok(written)
}

/// "vertebral artery V2" -> "vertebral-artery-v2".
pub fn slug(s: &str) -> String {
    let mut out = String::new();
    for c in s.chars() {
        if c.is_ascii_alphanumeric() {
            out.push(c.to_ascii_lowercase());
        } else if !out.ends_with('-') && !out.is_empty() {
            out.push('-');
        }
    }
    out.trim_end_matches('-').to_string()
}
