//! Taking in the control loop's reports: telemetry, drive state, link
//! faults and the log lines they give rise to.

use super::*;

/// What the reports before this one showed, so that the log tells changes
/// (a grip that changed, a command that went stale, a link error that came
/// or went, a stroke that ran short) once, not every period.
#[derive(Clone, Debug, PartialEq)]
pub struct Seen {
    pub grips: Option<PerCart<GripState>>,
    pub stale_command: bool,
    pub link_error: Option<String>,
    pub stroke_short: bool,
    /// When the statistics on screen were last refreshed.
    pub stats_s: f64,
    /// A robot node's HOLD count and lease holder, as last reported.
    pub node_holds: u64,
    pub node_holder: Option<String>,
}

impl Default for Seen {
    fn default() -> Self {
        Seen {
            grips: None,
            stale_command: false,
            link_error: None,
            stroke_short: false,
            stats_s: f64::NEG_INFINITY,
            node_holds: 0,
            node_holder: None,
        }
    }
}

impl Model {
    /// The event log line of a trial event.
    pub(super) fn trial_logged(&mut self, e: &TrialEvent) {
        let text = match &e.kind {
            TrialKind::Started {
                number,
                target,
                method,
                time_limit_s,
            } => format!(
                "trial {number} started: {target}, {}, limit {time_limit_s:.0} s",
                method.as_str()
            ),
            TrialKind::BranchInsertion { number, count } => {
                format!("trial {number}: unintended branch insertion {count}")
            }
            TrialKind::Ended {
                number,
                target,
                outcome,
                duration_s,
                branch_insertions,
                ..
            } => format!(
                "trial {number} {}: {target} in {duration_s:.1} s, {branch_insertions} branch insertions",
                match outcome {
                    Outcome::Success => "reached the target",
                    Outcome::Failure => "failed",
                    Outcome::TimeLimit => "failed: time limit",
                }
            ),
        };
        self.log(e.time_s, Severity::Info, text);
    }

    /// Takes in one control report: what changed is logged once, faults
    /// and a lost link hold, the chart and the exchange follow, the screen
    /// is redrawn when something on it changed.
    pub(super) fn control(&mut self, r: ControlReport, now_s: f64) {
        self.follow_referencing(&r);
        self.follow_drive(&r);
        self.follow_grips(&r);
        self.hold_on_faults(&r, now_s);
        self.halt_on_stale_command(&r, now_s);
        self.hold_on_link_error(&r, now_s);
        self.follow_node(&r, now_s);
        self.chart.sample(r.time_s, r.ideal, r.instrument);
        self.follow_exchange(&r);
        // At rest, or nothing more to stop: the link is gone (the
        // firmware's watchdog holds the robot).
        if self.quitting.is_some() && (r.at_rest || r.link_error.is_some()) {
            self.quit_done = true;
        }
        if self.visible_change(&r) || now_s - self.seen.stats_s >= STATS_REFRESH_S {
            self.seen.stats_s = now_s;
            self.dirty = true;
        }
        self.report = Some(r);
    }

    /// The referencing phases the drive reports, and its end.
    fn follow_referencing(&mut self, r: &ControlReport) {
        let t = r.time_s;
        if let (Some(shown), Some(d)) = (self.referencing, &r.drive) {
            if d.reference != shown && d.reference.is_some() {
                let phase = d.reference.map(|p| p.describe()).unwrap_or_default();
                let severity = match d.reference {
                    Some(crate::drive::ReferencePhase::Unanswered(_)) => Severity::Warning,
                    _ => Severity::Info,
                };
                self.log(t, severity, format!("referencing: {phase}"));
                self.referencing = Some(d.reference);
            } else if d.reference.is_none() && shown.is_some() {
                // The drive ended it: done, or a stop.
                self.referencing = None;
                if d.unreferenced {
                    self.log(t, Severity::Warning, "referencing ended unfinished".into());
                } else {
                    self.log(t, Severity::Info, "carts referenced: READY".into());
                }
            }
        }
    }

    /// Handovers and a stroke that ran short.
    fn follow_drive(&mut self, r: &ControlReport) {
        let t = r.time_s;
        if let Some(d) = &r.drive {
            if d.handover {
                self.log(
                    t,
                    Severity::Info,
                    format!("handover: cart {} leads", d.leader),
                );
                self.chart.handover(t, r.instrument);
            }
            let short = d.fell_short();
            if short && !self.seen.stroke_short {
                self.log(
                    t,
                    Severity::Warning,
                    "stroke ran short: instrument slowed".into(),
                );
            }
            self.seen.stroke_short = short;
        }
    }

    /// Each grip that changed.
    fn follow_grips(&mut self, r: &ControlReport) {
        let t = r.time_s;
        if let Some(tel) = &r.telemetry {
            let grips = PerCart(CartId::ALL.map(|c| tel.carts[c].grip));
            if let Some(prev) = self.seen.grips {
                for c in CartId::ALL {
                    if grips[c] != prev[c] {
                        self.log(t, Severity::Info, format!("cart {c} {}", grips[c].label()));
                    }
                }
            }
            self.seen.grips = Some(grips);
        }
    }

    /// Every fault the robot reported holds the robot (grips kept).
    fn hold_on_faults(&mut self, r: &ControlReport, now_s: f64) {
        let t = r.time_s;
        for f in &r.faults {
            self.fault_count += 1;
            // A fault is a stop like any other: the robot is held (grips
            // kept) until the operator has looked and resumes.
            if self.stops.hold {
                self.log(t, Severity::Fault, format!("fault: {f}"));
            } else {
                self.stops.hold = true;
                self.stop_motion(now_s, "fault");
                let key = self.keymap.label(Action::Hold);
                self.log(
                    t,
                    Severity::Fault,
                    format!("fault: {f}: HOLD; {key} resumes"),
                );
            }
        }
    }

    /// A robot node's HOLD holds this console too (the operator resumes it
    /// with the hold key, which the node needs); who holds control is news.
    fn follow_node(&mut self, r: &ControlReport, now_s: f64) {
        let Some(v) = &r.remote else {
            return;
        };
        let t = r.time_s;
        if v.holder != self.seen.node_holder {
            let text = match (&v.holder, v.holds_control) {
                (_, true) => "control: this console holds it".to_string(),
                (Some(h), false) => format!("control: held by {h} (read-only here)"),
                (None, false) => "control: nobody holds it".to_string(),
            };
            self.log(t, Severity::Info, text);
            self.seen.node_holder = v.holder.clone();
        }
        if v.holds > self.seen.node_holds {
            self.seen.node_holds = v.holds;
            // A HOLD already over (before this console connected) is not news.
            let Some(why) = v.hold.clone() else {
                return;
            };
            if v.holds_control && !self.stops.hold && !self.stops.estop {
                self.stops.hold = true;
                self.stop_motion(now_s, "node hold");
                let key = self.keymap.label(Action::Hold);
                self.log(
                    t,
                    Severity::Fault,
                    format!("node: HOLD: {why}; {key} resumes"),
                );
            } else {
                self.log(t, Severity::Warning, format!("node: HOLD: {why}"));
            }
        }
    }

    /// A command that went stale halts every motion.
    fn halt_on_stale_command(&mut self, r: &ControlReport, now_s: f64) {
        let t = r.time_s;
        if r.stale_command && !self.seen.stale_command {
            // A stop like any other: nothing that generates motion (an assist,
            // a correction) resumes by itself when the console comes back.
            let had_assist = self.assists.active.is_some();
            self.stop_motion(now_s, "operator input stale");
            self.stops.stopped = true;
            self.log(
                t,
                Severity::Warning,
                if had_assist {
                    "operator input stale: halted; assists ended".into()
                } else {
                    "operator input stale: halted".into()
                },
            );
        }
        self.seen.stale_command = r.stale_command;
    }

    /// A link fault holds until the operator re-arms; later changes of it are news.
    fn hold_on_link_error(&mut self, r: &ControlReport, now_s: f64) {
        let t = r.time_s;
        // A stale link's age grows every step; any other change of error
        // (a watchdog trip, then a restart) is news.
        let error_key = r.link_error.as_ref().map(|e| match e {
            crate::link::LinkError::Stale { .. } => "stale".to_string(),
            crate::link::LinkError::Late { .. } => "late".to_string(),
            e => e.to_string(),
        });
        // Reports computed before a re-arm reached the control loop still
        // carry the fault it cleared.
        let before_rearm = self.stops.before_rearm(t, self.settings.control_period_s);
        match &r.link_error {
            Some(e) if !(before_rearm || self.stops.hold && self.stops.link_fault) => {
                // HOLD until the operator re-arms: motion never resumes by
                // itself; and a fault still there after a re-arm holds again.
                self.stops.hold = true;
                self.stops.link_fault = true;
                // A link fault is a fault like the robot's own: counted.
                self.fault_count += 1;
                self.stop_motion(now_s, "link fault");
                let key = self.keymap.label(Action::Hold);
                self.log(
                    t,
                    Severity::Fault,
                    format!("{e}: HOLD; {key} re-arms once the link is back"),
                );
            }
            Some(e) if self.seen.link_error.is_some() && error_key != self.seen.link_error => {
                self.fault_count += 1;
                self.log(t, Severity::Fault, format!("{e}"));
            }
            None if self.seen.link_error.is_some() => {
                self.log(t, Severity::Info, "link back".into())
            }
            _ => {}
        }
        self.seen.link_error = error_key;
    }

    /// The exchange phases the drive reports, and its end.
    fn follow_exchange(&mut self, r: &ControlReport) {
        let t = r.time_s;
        if let Some(e) = &mut self.exchange {
            if r.exchange != e.phase {
                if let Some(p) = r.exchange {
                    if p != ExchangePhase::Done {
                        let text = format!("exchange: {}", p.describe());
                        e.phase = Some(p);
                        let sev = if p.instrument_free() {
                            Severity::Warning
                        } else {
                            Severity::Info
                        };
                        self.log(t, sev, text);
                    }
                }
            }
            let e = self.exchange.unwrap_or_else(|| unreachable!());
            // Only the drive says an exchange is over: a report without
            // telemetry (the drive not stepped) says nothing of it.
            let finished =
                e.request == ExchangeRequest::Close && r.exchange == Some(ExchangePhase::Done);
            if finished {
                let took = t - e.started_s;
                let text = if e.cancelled {
                    format!(
                        "exchange cancelled after {took:.1} s: {} clamped again",
                        self.profile().name
                    )
                } else {
                    format!(
                        "exchange done in {took:.1} s: {} loaded",
                        self.profile().name
                    )
                };
                self.exchange = None;
                self.stops.stopped = true;
                self.log(t, Severity::Info, text);
                if !e.cancelled {
                    // The chart is the loaded instrument's: the next one's
                    // depth and angle count afresh, not as a drop.
                    self.chart.clear();
                }
                // Its length stops need to know where its tip is.
                if !e.cancelled && self.profile().max_travel_mm().is_some() {
                    self.length_typed.clear();
                    self.pending = Some(Pending::InsertedLength);
                }
            }
        }
    }

    /// Whether a new report changes what the screen shows.
    pub(super) fn visible_change(&self, new: &ControlReport) -> bool {
        let Some(old) = &self.report else { return true };
        let counts = |h: Option<crate::link::LinkHealth>| {
            h.map(|h| (h.lost_frames, h.bad_frames_in, h.bad_frames_out))
        };
        if counts(old.link_health) != counts(new.link_health) {
            return true;
        }
        let moved = |a: f64, b: f64| (a - b).abs() >= 0.005;
        match (&old.telemetry, &new.telemetry) {
            (Some(o), Some(n)) => {
                CartId::ALL.iter().any(|&c| {
                    o.carts[c].grip != n.carts[c].grip
                        || Axis::ALL.iter().any(|&a| {
                            moved(o.carts[c].axes[a].position, n.carts[c].axes[a].position)
                                || moved(o.carts[c].axes[a].velocity, n.carts[c].axes[a].velocity)
                        })
                }) || old.drive.map(|d| (d.leader, d.phase))
                    != new.drive.map(|d| (d.leader, d.phase))
                    || Axis::ALL.iter().any(|&a| moved(old.ideal[a], new.ideal[a]))
            }
            (None, None) => false,
            _ => true,
        }
    }
}
