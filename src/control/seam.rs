//! The seam between the console and the control loop: operator commands go
//! in, control reports come out (through the callback the loop was started
//! with). The in-process control thread is one side of it; a control loop
//! elsewhere plugs in behind the same two calls, and the console does not
//! fork.

use super::OperatorCommand;

/// A running control loop, as the console sees it.
pub trait ControlSeam: Send {
    /// The operator command in force from now on; the latest one wins.
    fn send(&self, command: OperatorCommand);
    /// Halts the robot (every axis to rest, grips as they are) and ends.
    fn shutdown(self: Box<Self>);
}
