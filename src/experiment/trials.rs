//! The summary of navigation trials (the paper's phantom figures), built
//! from the trial events of recorded sessions.

use crate::config::Method;
use crate::record::events::{Outcome, TrialKind};
use crate::record::{Entry, Recording};
use serde::Serialize;

/// One finished trial, for the summary.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TrialResult {
    pub session: String,
    pub number: u32,
    pub target: String,
    pub method: Method,
    pub outcome: Outcome,
    pub duration_s: f64,
    pub branch_insertions: u32,
}

/// Per target and method: the paper's phantom figures.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TrialSummary {
    pub target: String,
    pub method: Method,
    pub trials: usize,
    pub successes: usize,
    pub success_rate_pct: f64,
    /// Time to target over the successful trials.
    pub mean_time_s: Option<f64>,
    pub sd_time_s: Option<f64>,
    pub branch_insertions: u32,
    pub mean_branch_insertions: f64,
}

/// Sample standard deviation (n - 1); None below two values.
pub fn sample_sd(values: &[f64]) -> Option<f64> {
    if values.len() < 2 {
        return None;
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    Some((values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt())
}

/// Groups finished trials by target and method, in the order first seen.
pub fn summarise(results: &[TrialResult]) -> Vec<TrialSummary> {
    let mut keys: Vec<(String, Method)> = Vec::new();
    for r in results {
        if !keys.iter().any(|(t, m)| *t == r.target && *m == r.method) {
            keys.push((r.target.clone(), r.method));
        }
    }
    keys.into_iter()
        .map(|(target, method)| {
            let group: Vec<&TrialResult> = results
                .iter()
                .filter(|r| r.target == target && r.method == method)
                .collect();
            let times: Vec<f64> = group
                .iter()
                .filter(|r| r.outcome.succeeded())
                .map(|r| r.duration_s)
                .collect();
            let successes = times.len();
            let branch_insertions = group.iter().map(|r| r.branch_insertions).sum();
            TrialSummary {
                trials: group.len(),
                successes,
                success_rate_pct: 100.0 * successes as f64 / group.len() as f64,
                mean_time_s: (!times.is_empty())
                    .then(|| times.iter().sum::<f64>() / times.len() as f64),
                sd_time_s: sample_sd(&times),
                branch_insertions,
                mean_branch_insertions: branch_insertions as f64 / group.len() as f64,
                target,
                method,
            }
        })
        .collect()
}

/// The finished trials of a recording.
pub fn trial_results(rec: &Recording) -> Vec<TrialResult> {
    let session = rec
        .path
        .file_name()
        .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
    rec.entries
        .iter()
        .filter_map(|e| match &e.entry {
            Entry::Trial(t) => match &t.kind {
                TrialKind::Ended {
                    number,
                    target,
                    method,
                    outcome,
                    duration_s,
                    branch_insertions,
                } => Some(TrialResult {
                    session: session.clone(),
                    number: *number,
                    target: target.clone(),
                    method: *method,
                    outcome: *outcome,
                    duration_s: *duration_s,
                    branch_insertions: *branch_insertions,
                }),
                _ => None,
            },
            _ => None,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_summary_counts_per_target_and_method() {
        let r = |target: &str, method, outcome, duration_s, branch_insertions| TrialResult {
            session: "s".into(),
            number: 0,
            target: target.into(),
            method,
            outcome,
            duration_s,
            branch_insertions,
        };
        let results = vec![
            r("va", Method::Robotic, Outcome::Success, 60.0, 1),
            r("va", Method::Robotic, Outcome::TimeLimit, 120.0, 3),
            r("va", Method::Robotic, Outcome::Success, 80.0, 0),
            r("ar", Method::Manual, Outcome::Success, 15.0, 0),
        ];
        let s = summarise(&results);
        assert_eq!(s.len(), 2);
        assert_eq!((s[0].trials, s[0].successes), (3, 2));
        assert!((s[0].success_rate_pct - 66.666_666).abs() < 1e-3);
        assert_eq!(s[0].mean_time_s, Some(70.0));
        // Sample SD of 60 and 80.
        assert!((s[0].sd_time_s.unwrap() - 200f64.sqrt()).abs() < 1e-9);
        assert_eq!(s[0].branch_insertions, 4);
        assert_eq!(s[1].sd_time_s, None);
        assert_eq!(s[1].success_rate_pct, 100.0);
    }
}
