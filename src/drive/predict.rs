//! The robot as it will be when a setpoint acts.
//!
//! A setpoint written now acts on the robot only after the link's delay,
//! and the setpoints still on their way act before it. A strategy deciding
//! on the measured state would, for instance, see a follower still clamped
//! whose release is already on its way and release the other gripper too,
//! or clamp onto an instrument whose velocity an earlier setpoint is about
//! to change. So the drive decides on the state predicted for the instant
//! its setpoint acts: the measurement advanced through every setpoint in
//! flight, with the axes' own motion (`robot::follow`) and the grippers'
//! clamp and release times. Steppers follow their commands open loop, so
//! the axes are predicted as well as they are measured. A gripper reports
//! only its state, not how far a transition has gone, so its engagement is
//! carried as a range, and the prediction calls it clamped only when the
//! whole range is, released only when the whole range is.

use std::collections::VecDeque;

use super::DriveParams;
use crate::robot::{
    Axis, AxisCommand, CartId, GripCommand, GripState, PerCart, Setpoint, Telemetry,
};

/// Integration step of the prediction, as fine as the simulated robot's.
const STEP_S: f64 = 0.000_25;

/// Setpoints in flight a predictor keeps room for from the start: a
/// control loop catching up after a stall sends several within one link
/// delay, and a queue that grew then would cost the control step an
/// allocation. Far more than any burst; beyond it the oldest go.
const IN_FLIGHT_ROOM: usize = 256;

#[derive(Debug)]
pub struct Predictor {
    /// Setpoints sent, each with the robot time of the telemetry it was
    /// decided on (it acts the link's delay later), oldest first.
    sent: VecDeque<(f64, Setpoint)>,
    /// The grippers as last predicted at the telemetry's time.
    known: Option<(f64, PerCart<Grip>)>,
}

impl Default for Predictor {
    fn default() -> Self {
        Predictor {
            sent: VecDeque::with_capacity(IN_FLIGHT_ROOM),
            known: None,
        }
    }
}

/// A copy keeps the room too (a derived clone would size the queue to its
/// length, and the copy would grow it in its steady state).
impl Clone for Predictor {
    fn clone(&self) -> Self {
        let mut sent = VecDeque::with_capacity(IN_FLIGHT_ROOM.max(self.sent.len()));
        sent.extend(self.sent.iter().copied());
        Predictor {
            sent,
            known: self.known,
        }
    }
}

impl Predictor {
    /// A setpoint decided on telemetry of robot time `at_s` has been sent.
    pub fn record(&mut self, at_s: f64, setpoint: Setpoint) {
        if self.sent.len() >= IN_FLIGHT_ROOM {
            self.sent.pop_front();
        }
        self.sent.push_back((at_s, setpoint));
    }

    /// Forgets what was sent (a link that restarted, a re-arm).
    pub fn clear(&mut self) {
        self.sent.clear();
        self.known = None;
    }

    /// Whether every setpoint that may still act on the robot (the one
    /// acting by the stated delay and those on their way; after the last
    /// `predict`) told cart `id` the velocities it told the other cart, on
    /// every axis within `tolerance`. A real delay shorter than the stated
    /// one lets these act sooner than predicted, in any order of arrival
    /// times, but never lets an older one act.
    pub fn told_alike(&self, id: CartId, tolerance: crate::robot::PerAxis<f64>) -> bool {
        self.sent.iter().all(|(_, sp)| {
            Axis::ALL.iter().all(|&axis| {
                match (sp.carts[id].axes[axis], sp.carts[id.other()].axes[axis]) {
                    (AxisCommand::Velocity(a), AxisCommand::Velocity(b)) => {
                        (a - b).abs() <= tolerance[axis]
                    }
                    _ => false,
                }
            })
        })
    }

    /// The robot `d.latency_s` after `tel`: the instant a setpoint decided
    /// on `tel` acts, just before it does.
    pub fn predict(&mut self, tel: &Telemetry, d: &DriveParams) -> Telemetry {
        let latency = d.latency_s;
        let t0 = tel.time_s;
        let end = t0 + latency;
        let mut out = *tel;
        out.time_s = end;
        if latency <= 0.0 || !t0.is_finite() {
            self.sent.clear();
            self.known = None;
            return out;
        }
        let arrives = |at: f64| at + latency;
        let times = (d.clamp_time_s, d.release_time_s);
        // The grippers as the commands sent have made them, carried from the
        // last prediction through what arrived since; as reported wherever
        // the robot disagrees (it knows best, but reports only the state,
        // not how far a transition has gone).
        let mut grips = match self.known.take() {
            Some((t_prev, mut g)) if t_prev <= t0 => {
                for &(at, sp) in &self.sent {
                    let t = arrives(at);
                    if t > t_prev + 1e-12 && t <= t0 + 1e-12 {
                        for c in CartId::ALL {
                            g[c].command(sp.carts[c].grip, t);
                        }
                    }
                }
                g
            }
            _ => PerCart(CartId::ALL.map(|c| Grip::reported(&tel.carts[c], t0, times))),
        };
        for c in CartId::ALL {
            if grips[c].at(t0).0 != tel.carts[c].grip {
                grips[c] = Grip::reported(&tel.carts[c], t0, times);
            }
        }
        // Keep the setpoint acting at t0 (the latest already arrived) and
        // those still on their way.
        while self.sent.len() >= 2 && arrives(self.sent[1].0) <= t0 + 1e-12 {
            self.sent.pop_front();
        }
        // The command acting from t0 on: the latest arrived, or (before the
        // first) every axis keeping its velocity.
        let mut acting: Option<Setpoint> = None;
        // The robot brakes by itself once a setpoint's lifetime runs out
        // without a newer one (a stalled console).
        let ttl = d.setpoint_ttl_s;
        let mut expires = f64::INFINITY;
        let mut next = 0;
        if let Some(&(at, sp)) = self.sent.front() {
            if arrives(at) <= t0 + 1e-12 {
                expires = arrives(at) + ttl;
                // Its grip command may not show in the telemetry yet (one
                // that arrived with it); given again it changes nothing.
                for c in CartId::ALL {
                    grips[c].command(sp.carts[c].grip, t0);
                }
                acting = Some(sp);
                next = 1;
            }
        }
        self.known = Some((t0, grips));
        let mut t = t0;
        while t < end - 1e-12 {
            let arrival = self.sent.get(next).map_or(end, |&(at, _)| arrives(at));
            if arrival <= t + 1e-12 {
                let sp = self.sent[next].1;
                for c in CartId::ALL {
                    grips[c].command(sp.carts[c].grip, t);
                }
                acting = Some(sp);
                expires = arrival + ttl;
                next += 1;
                continue;
            }
            if expires <= t + 1e-12 {
                if let Some(sp) = acting.as_mut() {
                    for c in CartId::ALL {
                        sp.carts[c].axes = crate::robot::PerAxis::new(
                            AxisCommand::Velocity(0.0),
                            AxisCommand::Velocity(0.0),
                        );
                    }
                }
                expires = f64::INFINITY;
            }
            let piece_end = arrival.min(end).min(expires);
            let n = ((piece_end - t) / STEP_S).ceil().max(1.0);
            let h = (piece_end - t) / n;
            for c in CartId::ALL {
                for axis in Axis::ALL {
                    let p = &d.axes[axis];
                    let s = &mut out.carts[c].axes[axis];
                    let command = acting.map_or(AxisCommand::Velocity(s.velocity), |sp| {
                        sp.carts[c].axes[axis]
                    });
                    for _ in 0..n as usize {
                        crate::robot::follow(s, command, p.return_speed, p.acceleration, h);
                        let half = p.half_stroke();
                        if s.position.abs() >= half {
                            s.position = s.position.clamp(-half, half);
                            if s.velocity * s.position > 0.0 {
                                s.velocity = 0.0;
                            }
                        }
                    }
                }
            }
            t = piece_end;
        }
        // The real delay may be shorter than the one told (a firmware that
        // applies a setpoint at its next cycle): a command on its way may
        // act at once or only at the end. So a gripper counts as clamped
        // (it holds) or released (its cart is free) only when it is so both
        // now and when this setpoint acts; otherwise it is in transition,
        // towards where the prediction says it goes.
        for c in CartId::ALL {
            let (predicted, since_s) = grips[c].at(end);
            let measured = tel.carts[c].grip;
            let state = match (predicted, measured) {
                (GripState::Clamped, GripState::Clamped) => GripState::Clamped,
                (GripState::Released, GripState::Released) => GripState::Released,
                (GripState::Clamped | GripState::Clamping, _) => GripState::Clamping,
                _ => GripState::Releasing,
            };
            out.carts[c].grip = state;
            out.carts[c].grip_since_s = if state == predicted {
                since_s
            } else {
                tel.carts[c].grip_since_s
            };
        }
        out
    }
}

/// A gripper's engagement (0 open, 1 closed) as a range, and the command
/// it follows since `since_s`.
#[derive(Clone, Copy, Debug)]
struct Grip {
    command: GripCommand,
    since_s: f64,
    /// Engagement at `since_s`, least and most.
    from: (f64, f64),
    /// When the state as reported was entered, carried while it lasts.
    state_since_s: f64,
    /// Clamp and release times (s).
    times: (f64, f64),
}

impl Grip {
    fn reported(cart: &crate::robot::CartTelemetry, t0: f64, times: (f64, f64)) -> Self {
        let since = cart.grip_since_s.min(t0);
        let (command, from, at) = match cart.grip {
            GripState::Clamped => (GripCommand::Clamp, (1.0, 1.0), t0),
            GripState::Released => (GripCommand::Release, (0.0, 0.0), t0),
            // Under way since `since`, from somewhere in between: at least
            // the time elapsed has been gained, at most all but a trace.
            GripState::Clamping => (GripCommand::Clamp, (0.0, 1.0 - 1e-6), since),
            GripState::Releasing => (GripCommand::Release, (1e-6, 1.0), since),
        };
        Grip {
            command,
            since_s: at,
            from,
            state_since_s: since,
            times,
        }
    }

    fn engagement(&self, t: f64) -> (f64, f64) {
        let dt = (t - self.since_s).max(0.0);
        match self.command {
            GripCommand::Clamp => {
                let k = dt / self.times.0;
                ((self.from.0 + k).min(1.0), (self.from.1 + k).min(1.0))
            }
            GripCommand::Release => {
                let k = dt / self.times.1;
                ((self.from.0 - k).max(0.0), (self.from.1 - k).max(0.0))
            }
        }
    }

    fn command(&mut self, command: GripCommand, t: f64) {
        if command == self.command {
            return;
        }
        let (before, _) = self.at(t);
        self.from = self.engagement(t);
        self.command = command;
        self.since_s = t;
        let (after, _) = self.at(t);
        if after != before {
            self.state_since_s = t;
        }
    }

    /// The state at `t`, as the robot will report it, and since when.
    fn at(&self, t: f64) -> (GripState, f64) {
        // The same slack as the robot's own clock (a 50 ms clamp reads as
        // done at a tick 50 ms on), and no more: a gripper called clamped a
        // moment before it is would let the other one open while neither
        // holds.
        const SLACK: f64 = 0.0;
        let (least, most) = self.engagement(t + 1e-9);
        match self.command {
            GripCommand::Clamp if least >= 1.0 - SLACK => {
                let done = self.since_s + (1.0 - self.from.0) * self.times.0;
                (GripState::Clamped, done.min(t).max(self.state_since_s))
            }
            GripCommand::Clamp => (GripState::Clamping, self.state_since_s),
            GripCommand::Release if most <= SLACK => {
                let done = self.since_s + self.from.1 * self.times.1;
                (GripState::Released, done.min(t).max(self.state_since_s))
            }
            GripCommand::Release => (GripState::Releasing, self.state_since_s),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::robot::{CartSetpoint, GripCommand};
    use crate::sim::SimRobot;

    fn setpoint(v: [f64; 2], grips: [GripCommand; 2]) -> Setpoint {
        let cart = |i: usize| CartSetpoint {
            axes: crate::robot::PerAxis::new(
                AxisCommand::Velocity(v[i]),
                AxisCommand::Velocity(-2.0 * v[i]),
            ),
            grip: grips[i],
        };
        Setpoint {
            carts: PerCart([cart(0), cart(1)]),
        }
    }

    /// Setpoints that act two periods late, grips turned round mid-way: the
    /// prediction at each step is the robot as it is when that step's
    /// setpoint acts, and a gripper turned round mid-release is never
    /// called clamped before it is.
    #[test]
    fn the_prediction_is_the_robot_when_the_setpoint_acts() {
        let config = Config::default();
        let mut d = DriveParams::from_config(&config);
        let period = d.control_period_s;
        d.latency_s = 2.0 * period;
        let mut robot = SimRobot::from_config(&config);
        let mut predictor = Predictor::default();
        let (c, r) = (GripCommand::Clamp, GripCommand::Release);
        // Cart B releases, is clamped again after 15 ms (mid-release), then
        // released and clamped once more; velocities change throughout.
        let plan: Vec<Setpoint> = (0..60)
            .map(|k| {
                let v = [5.0 + 0.5 * k as f64, 5.0 + 0.5 * k as f64];
                let b = match k {
                    10..=12 => r,
                    25..=40 => r,
                    _ => c,
                };
                setpoint(v, [c, b])
            })
            .collect();
        let mut in_flight: std::collections::VecDeque<Setpoint> = Default::default();
        let mut predictions: std::collections::VecDeque<Telemetry> = Default::default();
        let mut checked = 0;
        for sp in &plan {
            let tel = robot.telemetry();
            // The prediction made two steps ago was for now.
            if predictions.len() == 2 {
                let p = predictions.pop_front().unwrap();
                let now = tel;
                assert!((p.time_s - now.time_s).abs() < 1e-9);
                for cart in CartId::ALL {
                    for axis in Axis::ALL {
                        let (a, b) = (p.carts[cart].axes[axis], now.carts[cart].axes[axis]);
                        assert!(
                            (a.position - b.position).abs() < 1e-6
                                && (a.velocity - b.velocity).abs() < 1e-6,
                            "{cart} {} predicted {a:?}, is {b:?} at {:.3} s",
                            axis.name(),
                            now.time_s
                        );
                    }
                    let clamped = |g: GripState| g == GripState::Clamped;
                    assert!(
                        !clamped(p.carts[cart].grip) || clamped(now.carts[cart].grip),
                        "{cart} predicted clamped at {:.3} s but {:?}",
                        now.time_s,
                        now.carts[cart].grip
                    );
                    let released = |g: GripState| g == GripState::Released;
                    assert!(
                        !released(p.carts[cart].grip) || released(now.carts[cart].grip),
                        "{cart} predicted released at {:.3} s but {:?}",
                        now.time_s,
                        now.carts[cart].grip
                    );
                    checked += 1;
                }
            }
            predictions.push_back(predictor.predict(&tel, &d));
            predictor.record(tel.time_s, *sp);
            in_flight.push_back(*sp);
            // What acts during the next period: the setpoint sent two
            // periods ago (the robot holds still before the first).
            let acting = if in_flight.len() > 2 {
                in_flight.pop_front().unwrap()
            } else {
                setpoint([0.0, 0.0], [c, c])
            };
            robot.step(&acting, period);
        }
        assert_eq!(checked, 2 * (plan.len() - 2));
    }
}
