//! Random operator sessions through the whole console (model, control loop,
//! simulator) in virtual time: keys, exchanges, assists, marks, zeroing,
//! two gamepads, telemetry drop-outs, a console that freezes, a control loop
//! that stalls, focus loss, and every kind of stop. Checked every 10 ms:
//! - both grippers open only inside a confirmed exchange the console still
//!   shows;
//! - after any stop, no assist is left and, with no operator motion input
//!   since, the instrument comes to rest and stays there.

use crossterm::event::KeyCode;
use proptest::prelude::*;
use ratatui::Terminal;
use ratatui::backend::TestBackend;
use roboevi::config::Config;
use roboevi::console::jog::ReleaseMode;
use roboevi::console::pad::{PadButton, PadEvent, PadStick};
use roboevi::console::theme::Theme;
use roboevi::console::{Harness, Input, Model, run};
use roboevi::control::ControlLoop;
mod common;

use common::Wire;
use roboevi::link::SimLink;
use roboevi::robot::{CartId, GripState};

#[derive(Clone, Debug)]
enum Step {
    /// Hold a motion key (auto-repeat) this long.
    Hold(KeyCode, f64),
    /// Press one key.
    Key(KeyCode),
    Wait(f64),
    /// Connect, LB, stick: a pad driving (y), or its LB released.
    Pad {
        id: usize,
        lb: bool,
        y: f64,
    },
    Unplug(usize),
    /// The console takes nothing in this long.
    Freeze(f64),
    /// The control loop takes no step this long.
    Stall(f64),
    Focus(bool),
}

impl Step {
    /// A stop: afterwards no assist may be left.
    fn stops(&self) -> bool {
        matches!(
            self,
            Step::Key(KeyCode::Esc | KeyCode::Char(' ')) | Step::Freeze(_) | Step::Focus(false)
        )
    }

    fn moves(&self) -> bool {
        match self {
            Step::Hold(..) | Step::Pad { .. } => true,
            Step::Key(KeyCode::Char(c)) => "cp][}{1234jnrh".contains(*c),
            Step::Key(KeyCode::Enter) => true,
            _ => false,
        }
    }
}

fn step() -> impl Strategy<Value = Step> {
    let motion = prop_oneof![
        Just(KeyCode::Up),
        Just(KeyCode::Down),
        Just(KeyCode::Left),
        Just(KeyCode::Right)
    ];
    let keys = prop_oneof![
        Just('x'),
        Just('n'),
        Just('c'),
        Just('p'),
        Just(']'),
        Just('['),
        Just('}'),
        Just('m'),
        Just('j'),
        Just('z'),
        Just('1'),
        Just('2'),
        Just(' '),
        Just('h'),
        Just('r'),
        Just('t'),
    ]
    .prop_map(|c| Step::Key(KeyCode::Char(c)));
    prop_oneof![
        3 => (motion, 0.05..1.5f64).prop_map(|(k, d)| Step::Hold(k, d)),
        6 => keys,
        2 => Just(Step::Key(KeyCode::Enter)),
        1 => Just(Step::Key(KeyCode::Esc)),
        3 => (0.05..2.5f64).prop_map(Step::Wait),
        2 => (0usize..2, any::<bool>(), -1.0..1.0f64).prop_map(|(id, lb, y)| Step::Pad { id, lb, y }),
        1 => (0usize..2).prop_map(Step::Unplug),
        1 => (0.3..3.0f64).prop_map(Step::Freeze),
        1 => (0.01..0.2f64).prop_map(Step::Stall),
        1 => any::<bool>().prop_map(Step::Focus),
    ]
}

struct Session {
    model: Model,
    harness: Harness,
    terminal: Terminal<TestBackend>,
    now: f64,
    /// Stopped since then with no motion input after it: (stop time).
    rest_due: Option<f64>,
}

impl Session {
    fn new(off: Vec<(f64, f64)>) -> Session {
        let config = Config::default();
        let link = Box::new(Wire::dropout(SimLink::new(&config), off));
        let control = ControlLoop::new(&config, link);
        let model = Model::new(
            &config,
            config.keymap().unwrap(),
            ReleaseMode::RepeatTimeout { timeout_s: 0.12 },
            Theme::COLOR,
            control.link_name(),
        );
        let mut harness = Harness::new(control);
        // Heartbeats of the gamepad thread all along.
        let mut t = 0.0;
        while t < 200.0 {
            harness.pad(t, PadEvent::Heartbeat);
            t += 0.05;
        }
        Session {
            model,
            harness,
            terminal: Terminal::new(TestBackend::new(80, 24)).unwrap(),
            now: 0.0,
            rest_due: None,
        }
    }

    /// Runs to `t` in 10 ms slices, checking the invariants on each.
    fn run_to(&mut self, t: f64) -> Result<(), TestCaseError> {
        while self.now < t {
            let next = (self.now + 0.01).min(t);
            self.harness.until(next);
            run(&mut self.terminal, &mut self.model, &mut self.harness).unwrap();
            self.now = next;
            self.check()?;
        }
        Ok(())
    }

    fn check(&mut self) -> Result<(), TestCaseError> {
        let Some(r) = self.model.report.as_ref() else {
            return Ok(());
        };
        if let Some(tel) = &r.telemetry {
            let open = CartId::ALL
                .iter()
                .all(|&c| tel.carts[c].grip == GripState::Released);
            prop_assert!(
                !open || self.model.exchange.is_some(),
                "both grippers open at {:.2} s outside an exchange; log {:?}",
                self.now,
                self.log()
            );
        }
        if let Some(since) = self.rest_due {
            // Braking from full speed takes about 20 ms; a handover in
            // flight finishes its clamp (50 ms).
            // (The report's own time: a frozen console still holds one
            // from before the freeze.)
            if r.time_s - since > 0.3 {
                let v = r.instrument_velocity;
                prop_assert!(
                    v.trans == 0.0 && v.rot == 0.0,
                    "moving at {v:?} {:.2} s after a stop, no input since; log {:?}",
                    r.time_s - since,
                    self.log()
                );
            }
        }
        Ok(())
    }

    fn log(&self) -> Vec<String> {
        self.model
            .log
            .iter()
            .rev()
            .take(12)
            .map(|e| format!("{:.2} {}", e.time_s, e.text))
            .collect()
    }

    fn apply(&mut self, s: &Step) -> Result<(), TestCaseError> {
        if s.moves() {
            self.rest_due = None;
        }
        let t = self.now + 1e-4;
        match s {
            Step::Hold(k, d) => {
                let mut u = t;
                while u < t + d {
                    self.harness.input(u, Input::press(*k));
                    u += 1.0 / 30.0;
                }
                self.run_to(t + d)?;
            }
            Step::Key(k) => {
                self.harness.input(t, Input::press(*k));
                self.run_to(t)?;
            }
            Step::Wait(d) => self.run_to(self.now + d)?,
            Step::Pad { id, lb, y } => {
                let id = *id;
                self.harness.pad(
                    t,
                    PadEvent::Connected {
                        id,
                        name: format!("pad {id}"),
                    },
                );
                for (stick, value) in [(PadStick::LeftX, 0.0), (PadStick::LeftY, 0.0)] {
                    self.harness.pad(t, PadEvent::Stick { id, stick, value });
                }
                self.harness.pad(
                    t + 0.01,
                    PadEvent::Button {
                        id,
                        button: PadButton::LeftTrigger,
                        pressed: *lb,
                    },
                );
                self.harness.pad(
                    t + 0.02,
                    PadEvent::Stick {
                        id,
                        stick: PadStick::LeftY,
                        value: *y,
                    },
                );
                self.run_to(t + 0.03)?;
            }
            Step::Unplug(id) => {
                self.harness.pad(t, PadEvent::Disconnected { id: *id });
                self.run_to(t)?;
            }
            Step::Freeze(d) => {
                self.harness.freeze(t, *d);
                // And one UI tick: the console takes in what it missed.
                self.run_to(t + d + 0.03)?;
            }
            Step::Stall(d) => {
                self.harness.stall(t, *d);
                self.run_to(t + d)?;
            }
            Step::Focus(f) => {
                self.harness.input(t, Input::Focus(*f));
                self.run_to(t)?;
            }
        }
        if s.stops() {
            prop_assert!(
                self.model.assists.active.is_none(),
                "an assist survived {s:?}: {:?}",
                self.model.assists.active
            );
            // A pad left deflected with LB held must be centred again; a
            // held key's repeats have ended with the step.
            self.rest_due = Some(self.now);
        }
        Ok(())
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, max_shrink_iters: 200, .. ProptestConfig::default() })]
    #[test]
    fn random_sessions_keep_the_instrument_held_and_every_stop_a_stop(
        steps in prop::collection::vec(step(), 10..40),
        drop_at in 1.0..30.0f64,
        drop_s in 0.05..1.0f64,
    ) {
        let mut s = Session::new(vec![(drop_at, drop_at + drop_s)]);
        s.run_to(0.2)?;
        for step in &steps {
            s.apply(step)?;
        }
        s.run_to(s.now + 3.0)?;
    }
}
