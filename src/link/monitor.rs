//! Faults seen in telemetry: the simulator's fault rules applied to what a
//! robot reports, so that a real robot (or the firmware simulator behind the
//! wire) shows the same faults as the in-process simulator. Each fault is an
//! episode, reported once when it begins.

use crate::config::Config;
use crate::robot::{Axis, CartId, GripState, PerAxis, Telemetry};
use crate::sim::{FaultEvent, FaultKind, SimParams};

/// A cart within this of its hard end (mm, deg) has reached it: the
/// steppers' resolution, well inside any end margin.
const AT_END: PerAxis<f64> = PerAxis::new(1e-3, 1e-2);

type Key = (FaultKind, Option<CartId>, Option<Axis>);

#[derive(Clone, Debug)]
pub struct TelemetryMonitor {
    half_stroke: PerAxis<f64>,
    tolerance: PerAxis<f64>,
    instrument_free: bool,
    /// Episodes still going on.
    open: Vec<Key>,
    new: Vec<FaultEvent>,
}

impl TelemetryMonitor {
    pub fn new(config: &Config) -> Self {
        let sim = SimParams::from_config(config);
        TelemetryMonitor {
            half_stroke: config.axes().map(|_, p| p.half_stroke()),
            tolerance: sim.fault_tolerance,
            instrument_free: false,
            open: Vec::new(),
            new: Vec::new(),
        }
    }

    /// An operator-confirmed exchange has opened the grippers on purpose.
    pub fn set_exchange(&mut self, instrument_free: bool) {
        self.instrument_free = instrument_free;
    }

    /// Looks at one telemetry frame.
    pub fn check(&mut self, t: &Telemetry) {
        let mut now: Vec<(Key, f64)> = Vec::new();
        let carts = &t.carts;
        let clamped = |c: CartId| carts[c].grip == GripState::Clamped;
        for axis in Axis::ALL {
            let tol = self.tolerance[axis];
            let v = |c: CartId| carts[c].axes[axis].velocity;
            let instrument = match (clamped(CartId::A), clamped(CartId::B)) {
                (true, true) => {
                    let d = (v(CartId::A) - v(CartId::B)).abs();
                    if d > tol {
                        now.push(((FaultKind::ClampedCartsDiffer, None, Some(axis)), d));
                    }
                    // Both clamped: neither is in a transition to compare
                    // with the instrument.
                    None
                }
                (true, false) => Some(v(CartId::A)),
                (false, true) => Some(v(CartId::B)),
                (false, false) => None,
            };
            for c in CartId::ALL {
                let kind = match carts[c].grip {
                    GripState::Clamping => Some(FaultKind::ClampMismatch),
                    GripState::Releasing => Some(FaultKind::ReleaseMismatch),
                    _ => None,
                };
                if let (Some(kind), Some(vi)) = (kind, instrument) {
                    let d = (v(c) - vi).abs();
                    if d > tol {
                        now.push(((kind, Some(c), Some(axis)), d));
                    }
                }
                // An unreferenced cart's position is its drivers' count
                // from power-up, not a place in the stroke.
                let pos = carts[c].axes[axis].position;
                let referenced = carts[c].reference == crate::robot::Reference::Referenced;
                if referenced && pos.abs() >= self.half_stroke[axis] - AT_END[axis] {
                    now.push(((FaultKind::HardEnd, Some(c), Some(axis)), v(c).abs()));
                }
            }
        }
        if !clamped(CartId::A) && !clamped(CartId::B) && !self.instrument_free {
            now.push(((FaultKind::InstrumentUnheld, None, None), 0.0));
        }
        for &(key, magnitude) in &now {
            if !self.open.contains(&key) {
                self.new.push(FaultEvent {
                    kind: key.0,
                    cart: key.1,
                    axis: key.2,
                    start_s: t.time_s,
                    end_s: t.time_s,
                    magnitude,
                });
            }
        }
        self.open = now.into_iter().map(|(k, _)| k).collect();
    }

    /// Fault episodes that began since the last call, as text.
    pub fn take(&mut self) -> Vec<String> {
        self.new.drain(..).map(|f| f.to_string()).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::{AxisTelemetry, CartTelemetry, PerCart};

    fn cart(pos: f64, v: f64, grip: GripState) -> CartTelemetry {
        CartTelemetry {
            axes: PerAxis::new(
                AxisTelemetry {
                    position: pos,
                    velocity: v,
                },
                AxisTelemetry::default(),
            ),
            grip,
            grip_since_s: 0.0,
            reference: crate::robot::Reference::Referenced,
        }
    }

    fn tel(t: f64, a: CartTelemetry, b: CartTelemetry) -> Telemetry {
        Telemetry {
            time_s: t,
            carts: PerCart([a, b]),
        }
    }

    #[test]
    fn each_rule_of_the_simulator_is_seen_in_telemetry_once_per_episode() {
        let mut m = TelemetryMonitor::new(&Config::default());
        let ok = tel(
            0.0,
            cart(0.0, 5.0, GripState::Clamped),
            cart(0.0, 0.0, GripState::Released),
        );
        m.check(&ok);
        assert!(m.take().is_empty());
        // No gripper holds: reported once while it lasts.
        let unheld = tel(
            0.1,
            cart(0.0, 0.0, GripState::Releasing),
            cart(0.0, 0.0, GripState::Released),
        );
        m.check(&unheld);
        m.check(&unheld);
        let f = m.take();
        assert_eq!(f.len(), 1, "{f:?}");
        assert!(f[0].contains("instrument held by no gripper"), "{f:?}");
        // ... but not in an exchange.
        m.check(&ok);
        m.set_exchange(true);
        m.check(&unheld);
        assert!(m.take().is_empty());
        m.set_exchange(false);
        // Clamped carts that differ; a clamp at a mismatch; a hard end.
        m.check(&tel(
            0.2,
            cart(0.0, 5.0, GripState::Clamped),
            cart(0.0, 3.0, GripState::Clamped),
        ));
        m.check(&tel(
            0.3,
            cart(0.0, 5.0, GripState::Clamped),
            cart(0.0, 3.0, GripState::Clamping),
        ));
        m.check(&tel(
            0.4,
            cart(8.75, 5.0, GripState::Clamped),
            cart(0.0, 0.0, GripState::Released),
        ));
        let f = m.take().join("\n");
        assert!(f.contains("clamped carts moving differently"), "{f}");
        assert!(f.contains("clamp at a velocity mismatch, cart B"), "{f}");
        assert!(f.contains("cart at a hard stroke end, cart A"), "{f}");
    }

    /// Clamped carts moving alike, or apart by no more than the tolerance
    /// (its edge included), are no fault; beyond it they are, with the
    /// difference as the magnitude.
    #[test]
    fn clamped_carts_differ_only_beyond_the_tolerance() {
        let c = Config::default();
        let tol = SimParams::from_config(&c).fault_tolerance.trans;
        let mut m = TelemetryMonitor::new(&c);
        for (va, vb) in [(5.0, 5.0), (-7.0, -7.0), (0.0, tol), (tol, 0.0)] {
            m.check(&tel(
                0.0,
                cart(0.0, va, GripState::Clamped),
                cart(0.0, vb, GripState::Clamped),
            ));
            assert!(m.take().is_empty(), "A at {va}, B at {vb}");
        }
        m.check(&tel(
            0.1,
            cart(0.0, 5.0, GripState::Clamped),
            cart(0.0, 5.0 - 3.0 * tol, GripState::Clamped),
        ));
        m.check(&tel(
            0.2,
            cart(0.0, 5.0, GripState::Clamped),
            cart(0.0, 5.0, GripState::Clamped),
        ));
        let f = m.new.clone();
        assert_eq!(f.len(), 1, "{f:?}");
        assert_eq!(f[0].kind, FaultKind::ClampedCartsDiffer);
        assert!((f[0].magnitude - 3.0 * tol).abs() < 1e-9, "{f:?}");
    }

    /// A gripper that opens while its cart moves otherwise than the
    /// instrument held by the other is a release at a mismatch.
    #[test]
    fn a_release_at_a_mismatch_is_seen() {
        let mut m = TelemetryMonitor::new(&Config::default());
        let tol = SimParams::from_config(&Config::default())
            .fault_tolerance
            .trans;
        // Moving alike, or apart by the tolerance itself: no fault.
        for (va, vb) in [(5.0, 5.0), (0.0, tol), (tol, 0.0)] {
            m.check(&tel(
                0.0,
                cart(0.0, va, GripState::Clamped),
                cart(0.0, vb, GripState::Releasing),
            ));
            assert!(m.new.is_empty(), "A at {va}, B at {vb}: {:?}", m.new);
        }
        m.check(&tel(
            0.1,
            cart(0.0, 5.0, GripState::Clamped),
            cart(0.0, -5.0, GripState::Releasing),
        ));
        let f = m.new.clone();
        assert_eq!(f.len(), 1, "{f:?}");
        assert_eq!(
            (f[0].kind, f[0].cart),
            (FaultKind::ReleaseMismatch, Some(CartId::B))
        );
        assert!((f[0].magnitude - 10.0).abs() < 1e-9, "{f:?}");
    }
}
