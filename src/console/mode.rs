//! The console's state as the operator sees it, one word on the status bar.

/// What the operator sees as the console's state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    Ready,
    Run,
    Hold,
    EStop,
    Exchange,
    /// A cart's positions are not known yet: nothing moves.
    Unreferenced,
    Referencing,
    /// No telemetry yet: the robot has not answered, so nothing is known
    /// and nothing moves.
    Waiting,
}

impl Mode {
    pub fn label(self) -> &'static str {
        match self {
            Mode::Ready => "READY",
            Mode::Run => "RUN",
            Mode::Hold => "HOLD",
            Mode::EStop => "E-STOP",
            Mode::Exchange => "EXCHANGE",
            Mode::Unreferenced => "NOT REFERENCED",
            Mode::Referencing => "REFERENCING",
            Mode::Waiting => "WAITING",
        }
    }
}
