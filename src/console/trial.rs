//! Navigation trials, as in the paper's phantom experiment: the operator
//! picks a target, starts, marks each unintended branch insertion, and marks
//! success (target reached) or failure; a trial that runs past the time
//! limit ends as a failure. Every step is an event, recorded with the
//! session, from which `roboevi experiment trials` builds the summary
//! (`experiment::trials`). This is the console's trial state.

pub use crate::config::Method;
pub use crate::record::events::{Outcome, TrialEvent, TrialKind};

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
}
