//! Navigation trials, as in the paper's phantom experiment: the operator
//! picks a target, starts, marks each unintended branch insertion, and marks
//! success (target reached) or failure; a trial that runs past the time
//! limit ends as a failure. Every step is an event, recorded with the
//! session, from which `roboevi experiment trials` builds the summary.

use serde::{Deserialize, Serialize};

/// How the instrument is moved in a trial (the paper compares both).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    Robotic,
    Manual,
}

impl Method {
    pub fn as_str(self) -> &'static str {
        match self {
            Method::Robotic => "robotic",
            Method::Manual => "manual",
        }
    }

    pub fn other(self) -> Method {
        match self {
            Method::Robotic => Method::Manual,
            Method::Manual => Method::Robotic,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// The operator marked the target reached.
    Success,
    /// The operator gave up.
    Failure,
    /// The time limit ran out.
    TimeLimit,
}

impl Outcome {
    pub fn succeeded(self) -> bool {
        self == Outcome::Success
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum TrialKind {
    Started {
        number: u32,
        target: String,
        method: Method,
        time_limit_s: f64,
    },
    BranchInsertion {
        number: u32,
        count: u32,
    },
    Ended {
        number: u32,
        target: String,
        method: Method,
        outcome: Outcome,
        /// From start to the end mark (or the limit).
        duration_s: f64,
        branch_insertions: u32,
    },
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct TrialEvent {
    pub time_s: f64,
    #[serde(flatten)]
    pub kind: TrialKind,
}

#[derive(Clone, Debug, PartialEq)]
pub struct ActiveTrial {
    pub number: u32,
    pub target: String,
    pub method: Method,
    pub started_s: f64,
    pub branch_insertions: u32,
}

/// The trial state of a console session.
#[derive(Clone, Debug, PartialEq)]
pub struct Trials {
    pub targets: Vec<String>,
    pub time_limit_s: f64,
    /// The method the next trial uses.
    pub method: Method,
    pub active: Option<ActiveTrial>,
    /// Everything that happened, in order.
    pub events: Vec<TrialEvent>,
}

impl Trials {
    pub fn new(targets: Vec<String>, time_limit_s: f64, method: Method) -> Self {
        Trials {
            targets,
            time_limit_s,
            method,
            active: None,
            events: Vec::new(),
        }
    }

    fn next_number(&self) -> u32 {
        self.events
            .iter()
            .filter(|e| matches!(e.kind, TrialKind::Started { .. }))
            .count() as u32
            + 1
    }

    /// Starts a trial on target `i`; None if there is no such target or a
    /// trial runs.
    pub fn start(&mut self, i: usize, now_s: f64) -> Option<&TrialEvent> {
        if self.active.is_some() {
            return None;
        }
        let target = self.targets.get(i)?.clone();
        let number = self.next_number();
        self.active = Some(ActiveTrial {
            number,
            target: target.clone(),
            method: self.method,
            started_s: now_s,
            branch_insertions: 0,
        });
        self.events.push(TrialEvent {
            time_s: now_s,
            kind: TrialKind::Started {
                number,
                target,
                method: self.method,
                time_limit_s: self.time_limit_s,
            },
        });
        self.events.last()
    }

    pub fn branch(&mut self, now_s: f64) -> Option<&TrialEvent> {
        let a = self.active.as_mut()?;
        a.branch_insertions += 1;
        let (number, count) = (a.number, a.branch_insertions);
        self.events.push(TrialEvent {
            time_s: now_s,
            kind: TrialKind::BranchInsertion { number, count },
        });
        self.events.last()
    }

    pub fn end(&mut self, outcome: Outcome, now_s: f64) -> Option<&TrialEvent> {
        let a = self.active.take()?;
        let duration_s = match outcome {
            Outcome::TimeLimit => self.time_limit_s,
            _ => (now_s - a.started_s).min(self.time_limit_s),
        };
        self.events.push(TrialEvent {
            time_s: now_s,
            kind: TrialKind::Ended {
                number: a.number,
                target: a.target,
                method: a.method,
                outcome,
                duration_s,
                branch_insertions: a.branch_insertions,
            },
        });
        self.events.last()
    }

    /// Ends a trial whose time ran out.
    pub fn check_limit(&mut self, now_s: f64) -> Option<&TrialEvent> {
        let over = self
            .active
            .as_ref()
            .is_some_and(|a| now_s - a.started_s >= self.time_limit_s);
        if over {
            self.end(Outcome::TimeLimit, now_s)
        } else {
            None
        }
    }

    /// Seconds since the running trial started.
    pub fn elapsed_s(&self, now_s: f64) -> Option<f64> {
        self.active.as_ref().map(|a| now_s - a.started_s)
    }
}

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_trial_runs_from_start_to_mark_and_the_limit_ends_it() {
        let mut t = Trials::new(vec!["aortic root".into()], 120.0, Method::Robotic);
        assert!(t.start(3, 0.0).is_none(), "no such target");
        t.start(0, 10.0).unwrap();
        assert!(t.start(0, 11.0).is_none(), "one trial at a time");
        t.branch(20.0);
        t.branch(25.0);
        match &t.end(Outcome::Success, 52.5).unwrap().kind {
            TrialKind::Ended {
                duration_s,
                branch_insertions,
                number,
                ..
            } => {
                assert_eq!(*duration_s, 42.5);
                assert_eq!(*branch_insertions, 2);
                assert_eq!(*number, 1);
            }
            other => panic!("{other:?}"),
        }
        t.start(0, 100.0).unwrap();
        assert!(t.check_limit(219.9).is_none());
        match &t.check_limit(220.0).unwrap().kind {
            TrialKind::Ended {
                outcome,
                duration_s,
                number,
                ..
            } => {
                assert_eq!(*outcome, Outcome::TimeLimit);
                assert_eq!(*duration_s, 120.0);
                assert_eq!(*number, 2);
            }
            other => panic!("{other:?}"),
        }
        assert!(t.active.is_none());
        assert!(t.branch(230.0).is_none(), "no trial runs");
    }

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
