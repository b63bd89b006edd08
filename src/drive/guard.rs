//! The last word before a setpoint leaves the drive. Whatever a strategy
//! asks for, the guard keeps the safety rules:
//! - no gripper releases unless the other cart is fully clamped and told to
//!   stay so: at least one gripper always holds the instrument;
//! - no released gripper starts to clamp while its cart moves at another
//!   velocity than the clamped cart;
//! - carts whose grippers touch the instrument get the same velocity;
//! - no axis is commanded faster than it can brake before its hard end
//!   (less the end margin) after running on at that speed for the horizon
//!   the robot applies a setpoint by itself (`DriveParams::horizon_s`): a
//!   console that stalls cannot drive a cart into its end.
//!
//! A strategy that works never triggers it; each intervention is reported.

use super::{DriveParams, commanded_velocity};
use crate::config::AxisParams;
use crate::robot::{
    Axis, AxisCommand, CartId, GripCommand, GripState, PerCart, Setpoint, Telemetry,
};
use serde::{Deserialize, Serialize};

/// Which rules the guard had to enforce on a step.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema,
)]
pub struct GuardReport {
    /// A velocity was cut to keep a cart clear of its hard end.
    pub envelope: PerCart<bool>,
    /// Two engaged carts were asked for different velocities.
    pub unified: bool,
    /// A gripper command was refused.
    pub grip_vetoed: PerCart<bool>,
}

impl GuardReport {
    pub fn any(&self) -> bool {
        self.unified
            || CartId::ALL
                .iter()
                .any(|&c| self.envelope[c] || self.grip_vetoed[c])
    }
}

/// Highest speed towards an end `room` away that still allows braking to
/// rest before it after running on at that speed for `horizon_s`.
fn envelope_speed(room: f64, a: f64, horizon_s: f64) -> f64 {
    // A room that is not a number gives 0, not NaN.
    if room.is_nan() || room <= 0.0 {
        0.0
    } else {
        a * (-horizon_s + (horizon_s * horizon_s + 2.0 * room / a).sqrt())
    }
}

/// `v` cut, if need be, so that an axis at `position` can still stop clear
/// of the hard end it moves towards (less the end margin) after `horizon_s`
/// at that speed. A position or velocity that is not a number gives 0.
pub fn envelope(v: f64, position: f64, p: &AxisParams, horizon_s: f64) -> f64 {
    if !v.is_finite() || !position.is_finite() {
        return 0.0;
    }
    let room = p.half_stroke() - p.end_margin - v.signum() * position;
    let max = envelope_speed(room, p.acceleration, horizon_s);
    if v.abs() <= max { v } else { v.signum() * max }
}

/// Whether a clamp of `id` now would close a released gripper onto the
/// instrument that the other, clamped, cart moves otherwise (beyond the
/// match tolerance on any axis; a velocity that is not a number is a
/// mismatch).
pub(crate) fn clamp_at_a_mismatch(tel: &Telemetry, id: CartId, d: &DriveParams) -> bool {
    let other = id.other();
    tel.carts[id].grip == GripState::Released
        && tel.carts[other].grip == GripState::Clamped
        && Axis::ALL.iter().any(|&axis| {
            let diff =
                (tel.carts[id].axes[axis].velocity - tel.carts[other].axes[axis].velocity).abs();
            diff.is_nan() || diff > d.axes[axis].match_tolerance
        })
}

/// `instrument_free`: an operator-confirmed exchange has opened the
/// grippers; the rule that one always holds is lifted, and only then.
pub fn apply(
    mut sp: Setpoint,
    tel: &Telemetry,
    d: &DriveParams,
    instrument_free: bool,
) -> (Setpoint, GuardReport) {
    let mut report = GuardReport::default();

    // Stay clear of the hard ends.
    for id in CartId::ALL {
        for axis in Axis::ALL {
            let p = &d.axes[axis];
            let limit = p.half_stroke() - p.end_margin;
            let pos = tel.carts[id].axes[axis].position;
            let cmd = &mut sp.carts[id].axes[axis];
            match *cmd {
                AxisCommand::Velocity(v) => {
                    let cut = envelope(v, pos, p, d.horizon_s());
                    if cut != v {
                        *cmd = AxisCommand::Velocity(cut);
                        report.envelope[id] = true;
                    }
                }
                AxisCommand::Position(x) if x.is_finite() && pos.is_finite() => {
                    *cmd = AxisCommand::Position(x.clamp(-limit, limit));
                }
                AxisCommand::Position(_) => {
                    *cmd = AxisCommand::Velocity(0.0);
                    report.envelope[id] = true;
                }
            }
        }
    }

    // Grippers: one always holds; none clamps onto a moving instrument.
    for id in CartId::ALL {
        let other = id.other();
        let other_holds = tel.carts[other].grip == GripState::Clamped
            && sp.carts[other].grip == GripCommand::Clamp;
        match sp.carts[id].grip {
            GripCommand::Release
                if !other_holds
                    && !instrument_free
                    && tel.carts[id].grip != GripState::Released =>
            {
                sp.carts[id].grip = GripCommand::Clamp;
                report.grip_vetoed[id] = true;
            }
            GripCommand::Clamp if clamp_at_a_mismatch(tel, id, d) => {
                sp.carts[id].grip = GripCommand::Release;
                report.grip_vetoed[id] = true;
            }
            _ => {}
        }
    }
    // Carts that both touch the instrument, or are about to, move alike. (A
    // cart that starts to clamp while the envelope trims the other one must
    // be trimmed with it.)
    let engaged =
        |c: CartId| tel.carts[c].grip.is_engaged() || sp.carts[c].grip == GripCommand::Clamp;
    if engaged(CartId::A) && engaged(CartId::B) {
        for axis in Axis::ALL {
            let a = commanded_velocity(sp.carts[CartId::A].axes[axis]);
            let b = commanded_velocity(sp.carts[CartId::B].axes[axis]);
            let common = match (a, b) {
                (Some(a), Some(b)) if a == b => continue,
                // The same direction: the slower of the two.
                (Some(a), Some(b)) if a.signum() == b.signum() => a.signum() * a.abs().min(b.abs()),
                (Some(v), None) | (None, Some(v)) => v,
                _ => 0.0,
            };
            report.unified = true;
            for id in CartId::ALL {
                sp.carts[id].axes[axis] = AxisCommand::Velocity(common);
            }
        }
    }

    (sp, report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::robot::{AxisTelemetry, CartSetpoint, CartTelemetry, PerAxis};

    fn params() -> DriveParams {
        DriveParams::from_config(&Config::default())
    }

    /// The guard outside an exchange.
    fn apply(sp: Setpoint, t: &Telemetry, d: &DriveParams) -> (Setpoint, GuardReport) {
        super::apply(sp, t, d, false)
    }

    /// A velocity or a position that is not a number (or not finite)
    /// stops the axis; each on its own is enough.
    #[test]
    fn an_envelope_of_anything_not_a_number_is_rest() {
        let p = Config::default().axes().trans;
        for (v, x) in [
            (f64::NAN, 0.0),
            (5.0, f64::NAN),
            (f64::INFINITY, 0.0),
            (5.0, f64::NEG_INFINITY),
            (f64::NAN, f64::NAN),
        ] {
            assert_eq!(envelope(v, x, &p, 0.01), 0.0, "v {v}, position {x}");
        }
        assert_eq!(envelope(5.0, 0.0, &p, 0.01), 5.0);
        assert!(envelope(5.0, p.half_stroke() - p.end_margin, &p, 0.01) == 0.0);
    }

    #[test]
    fn only_an_exchange_may_release_the_last_clamped_gripper() {
        let t = tel(
            cart(0.0, 0.0, GripState::Clamped),
            cart(0.0, 0.0, GripState::Released),
        );
        let both = sp(
            vel(0.0, GripCommand::Release),
            vel(0.0, GripCommand::Release),
        );
        let (out, r) = apply(both, &t, &params());
        assert_eq!(out.carts[CartId::A].grip, GripCommand::Clamp);
        assert!(r.grip_vetoed[CartId::A]);
        let (out, r) = super::apply(both, &t, &params(), true);
        assert_eq!(out.carts[CartId::A].grip, GripCommand::Release);
        assert!(!r.any());
    }

    fn cart(trans_mm: f64, v_mm_s: f64, grip: GripState) -> CartTelemetry {
        CartTelemetry {
            axes: PerAxis::new(
                AxisTelemetry {
                    position: trans_mm,
                    velocity: v_mm_s,
                },
                AxisTelemetry::default(),
            ),
            grip,
            grip_since_s: 0.0,
            reference: crate::robot::Reference::Referenced,
        }
    }

    fn tel(a: CartTelemetry, b: CartTelemetry) -> Telemetry {
        Telemetry {
            time_s: 0.0,
            carts: PerCart([a, b]),
        }
    }

    fn sp(a: CartSetpoint, b: CartSetpoint) -> Setpoint {
        Setpoint {
            carts: PerCart([a, b]),
        }
    }

    fn vel(v: f64, grip: GripCommand) -> CartSetpoint {
        CartSetpoint {
            axes: PerAxis::new(AxisCommand::Velocity(v), AxisCommand::Velocity(0.0)),
            grip,
        }
    }

    #[test]
    fn refuses_to_release_the_only_clamped_gripper() {
        let t = tel(
            cart(0.0, 0.0, GripState::Clamped),
            cart(0.0, 0.0, GripState::Clamping),
        );
        let (out, r) = apply(
            sp(vel(0.0, GripCommand::Release), vel(0.0, GripCommand::Clamp)),
            &t,
            &params(),
        );
        assert_eq!(out.carts[CartId::A].grip, GripCommand::Clamp);
        assert!(r.grip_vetoed[CartId::A]);
        // Both asked to release: the first is kept clamped, the second may go.
        let t = tel(
            cart(0.0, 0.0, GripState::Clamped),
            cart(0.0, 0.0, GripState::Clamped),
        );
        let (out, _) = apply(
            sp(
                vel(0.0, GripCommand::Release),
                vel(0.0, GripCommand::Release),
            ),
            &t,
            &params(),
        );
        assert_eq!(out.carts[CartId::A].grip, GripCommand::Clamp);
        assert_eq!(out.carts[CartId::B].grip, GripCommand::Release);
    }

    #[test]
    fn refuses_to_clamp_at_a_velocity_mismatch() {
        let t = tel(
            cart(0.0, 10.0, GripState::Clamped),
            cart(0.0, 4.0, GripState::Released),
        );
        let (out, r) = apply(
            sp(vel(10.0, GripCommand::Clamp), vel(10.0, GripCommand::Clamp)),
            &t,
            &params(),
        );
        assert_eq!(out.carts[CartId::B].grip, GripCommand::Release);
        assert!(r.grip_vetoed[CartId::B] && !r.grip_vetoed[CartId::A]);
    }

    #[test]
    fn engaged_carts_get_the_same_velocity() {
        let t = tel(
            cart(0.0, 10.0, GripState::Clamped),
            cart(0.0, 10.0, GripState::Clamping),
        );
        let (out, r) = apply(
            sp(vel(10.0, GripCommand::Clamp), vel(12.0, GripCommand::Clamp)),
            &t,
            &params(),
        );
        assert_eq!(out.carts[CartId::B].axes.trans, AxisCommand::Velocity(10.0));
        assert!(r.unified);
    }

    #[test]
    fn cuts_speed_near_a_hard_end_so_the_cart_can_still_stop() {
        let d = params();
        let t = tel(
            cart(8.5, 19.0, GripState::Clamped),
            cart(0.0, 0.0, GripState::Released),
        );
        let (out, r) = apply(
            sp(
                vel(19.0, GripCommand::Clamp),
                vel(0.0, GripCommand::Release),
            ),
            &t,
            &d,
        );
        let AxisCommand::Velocity(v) = out.carts[CartId::A].axes.trans else {
            panic!()
        };
        let room = 8.75 - 0.1 - 8.5;
        assert!(v < 19.0 && v > 0.0);
        let travel = v * d.horizon_s() + v * v / (2.0 * 1000.0);
        assert!((travel - room).abs() < 1e-9, "{travel} vs {room}");
        assert!(r.envelope[CartId::A]);
        // Moving away from the end is not limited.
        let (out, r) = apply(
            sp(
                vel(-19.0, GripCommand::Clamp),
                vel(0.0, GripCommand::Release),
            ),
            &t,
            &d,
        );
        assert_eq!(
            out.carts[CartId::A].axes.trans,
            AxisCommand::Velocity(-19.0)
        );
        assert!(!r.any());
    }

    /// The report says the guard acted when any one thing was corrected,
    /// and only then.
    #[test]
    fn any_correction_at_all_is_reported() {
        assert!(!GuardReport::default().any());
        for c in CartId::ALL {
            let mut r = GuardReport::default();
            r.envelope[c] = true;
            assert!(r.any(), "envelope {c}");
            let mut r = GuardReport::default();
            r.grip_vetoed[c] = true;
            assert!(r.any(), "grip {c}");
        }
        let r = GuardReport {
            unified: true,
            ..GuardReport::default()
        };
        assert!(r.any());
    }

    /// Two carts touching the instrument get one velocity: the slower of
    /// two in the same direction, rest for two that disagree in direction,
    /// and a cart told to go to a position moves as the other instead.
    #[test]
    fn carts_that_touch_the_instrument_are_unified() {
        let d = params();
        let both = tel(
            cart(0.0, 0.0, GripState::Clamped),
            cart(0.0, 0.0, GripState::Clamped),
        );
        let goto = CartSetpoint {
            axes: PerAxis::new(AxisCommand::Position(3.0), AxisCommand::Velocity(0.0)),
            grip: GripCommand::Clamp,
        };
        for (a, b, common) in [
            (
                vel(10.0, GripCommand::Clamp),
                vel(6.0, GripCommand::Clamp),
                6.0,
            ),
            (
                vel(-4.0, GripCommand::Clamp),
                vel(-9.0, GripCommand::Clamp),
                -4.0,
            ),
            (
                vel(10.0, GripCommand::Clamp),
                vel(-5.0, GripCommand::Clamp),
                0.0,
            ),
            (vel(7.0, GripCommand::Clamp), goto, 7.0),
            (goto, vel(-2.0, GripCommand::Clamp), -2.0),
        ] {
            let (out, r) = apply(sp(a, b), &both, &d);
            assert!(r.unified);
            for c in CartId::ALL {
                assert_eq!(
                    out.carts[c].axes.trans,
                    AxisCommand::Velocity(common),
                    "{a:?} {b:?}"
                );
            }
        }
    }

    /// The clamp veto is for a released gripper about to close onto a
    /// moving instrument, and only then: a gripper already clamped or
    /// closing keeps its clamp whatever the velocities say (the carts are
    /// unified instead), and one whose partner does not hold is not judged
    /// against it.
    #[test]
    fn only_a_released_gripper_closing_next_to_a_clamped_one_is_vetoed() {
        let d = params();
        for (a, b, vetoed_b) in [
            (GripState::Clamped, GripState::Released, true),
            (GripState::Clamped, GripState::Clamped, false),
            (GripState::Clamped, GripState::Clamping, false),
            (GripState::Releasing, GripState::Released, false),
        ] {
            let t = tel(cart(0.0, 10.0, a), cart(0.0, 8.0, b));
            let (_, r) = apply(
                sp(vel(10.0, GripCommand::Clamp), vel(10.0, GripCommand::Clamp)),
                &t,
                &d,
            );
            assert_eq!(r.grip_vetoed[CartId::B], vetoed_b, "A {a:?}, B {b:?}");
            assert!(!r.grip_vetoed[CartId::A], "A {a:?}, B {b:?}");
        }
        // Matched means within the tolerance, its edge included.
        let mut d = params();
        d.axes.trans.match_tolerance = 0.125;
        for (vb, vetoed) in [(9.875, false), (9.874, true)] {
            let t = tel(
                cart(0.0, 10.0, GripState::Clamped),
                cart(0.0, vb, GripState::Released),
            );
            let (_, r) = apply(
                sp(vel(10.0, GripCommand::Clamp), vel(10.0, GripCommand::Clamp)),
                &t,
                &d,
            );
            assert_eq!(r.grip_vetoed[CartId::B], vetoed, "B at {vb}");
        }
    }

    /// A position target inside the stroke stays, one beyond it is cut to
    /// the stroke's usable end, and one that is not a number, or for an
    /// axis whose position is not known, becomes rest.
    #[test]
    fn position_targets_stay_inside_the_stroke_and_unknowns_are_rest() {
        let d = params();
        let limit = d.axes.trans.half_stroke() - d.axes.trans.end_margin;
        let goto = |x: f64| CartSetpoint {
            axes: PerAxis::new(AxisCommand::Position(x), AxisCommand::Velocity(0.0)),
            grip: GripCommand::Release,
        };
        let known = tel(
            cart(0.0, 0.0, GripState::Clamped),
            cart(0.0, 0.0, GripState::Released),
        );
        for (x, want, flagged) in [
            (3.0, AxisCommand::Position(3.0), false),
            (20.0, AxisCommand::Position(limit), false),
            (f64::NAN, AxisCommand::Velocity(0.0), true),
            (f64::INFINITY, AxisCommand::Velocity(0.0), true),
        ] {
            let (out, r) = apply(sp(vel(0.0, GripCommand::Clamp), goto(x)), &known, &d);
            assert_eq!(out.carts[CartId::B].axes.trans, want, "target {x}");
            assert_eq!(r.envelope[CartId::B], flagged, "target {x}");
        }
        let unknown = tel(
            cart(0.0, 0.0, GripState::Clamped),
            cart(f64::NAN, 0.0, GripState::Released),
        );
        let (out, r) = apply(sp(vel(0.0, GripCommand::Clamp), goto(3.0)), &unknown, &d);
        assert_eq!(out.carts[CartId::B].axes.trans, AxisCommand::Velocity(0.0));
        assert!(r.envelope[CartId::B]);
    }

    #[test]
    fn telemetry_that_is_not_a_number_stops_the_axis_and_vetoes_the_clamp() {
        let d = params();
        // A leader whose position is not known: no velocity passes.
        let t = tel(
            cart(f64::NAN, 0.0, GripState::Clamped),
            cart(0.0, 0.0, GripState::Released),
        );
        let (out, r) = apply(
            sp(
                vel(100.0, GripCommand::Clamp),
                vel(0.0, GripCommand::Release),
            ),
            &t,
            &d,
        );
        assert_eq!(out.carts[CartId::A].axes.trans, AxisCommand::Velocity(0.0));
        assert!(r.envelope[CartId::A]);
        // A follower whose velocity is not known may not clamp.
        let t = tel(
            cart(0.0, 10.0, GripState::Clamped),
            cart(0.0, f64::NAN, GripState::Released),
        );
        let (out, r) = apply(
            sp(vel(10.0, GripCommand::Clamp), vel(10.0, GripCommand::Clamp)),
            &t,
            &d,
        );
        assert_eq!(out.carts[CartId::B].grip, GripCommand::Release);
        assert!(r.grip_vetoed[CartId::B]);
    }
}
