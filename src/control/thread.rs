//! The control loop on its own thread at its own fixed period, and the stops
//! that reach it without waiting for the console.

use super::{ControlLoop, ControlReport, OperatorCommand, Timing};
use crate::link::Clock;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Asks, for the calling thread, real-time scheduling, and for the process
/// locked memory, each where the system grants it (root; or CAP_SYS_NICE,
/// and an unlimited RLIMIT_MEMLOCK).
pub fn keep_time() -> Timing {
    #[cfg(target_os = "linux")]
    {
        let realtime = crate::link::ask_realtime();
        use nix::sys::mman::{MlockAllFlags, mlockall};
        use nix::sys::resource::{RLIM_INFINITY, Resource, getrlimit};
        // Future allocations are locked too only where no limit can make
        // them fail: an unlimited RLIMIT_MEMLOCK, or root (which the limit
        // does not bind).
        let unbounded = nix::unistd::geteuid().is_root()
            || getrlimit(Resource::RLIMIT_MEMLOCK).is_ok_and(|(soft, _)| soft == RLIM_INFINITY);
        let memory_locked =
            unbounded && mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE).is_ok();
        Timing {
            realtime,
            memory_locked,
        }
    }
    #[cfg(not(target_os = "linux"))]
    Timing::default()
}

/// The control loop on its own thread, at its own period.
pub struct ControlThread {
    pub command: Arc<Mutex<OperatorCommand>>,
    pub stop: Arc<AtomicBool>,
    pub handle: std::thread::JoinHandle<()>,
}

/// Set by a panic anywhere in the console: the control loop halts the robot.
pub static PANIC_HALT: AtomicBool = AtomicBool::new(false);

/// Stops that reach the control thread directly, without waiting for the
/// console's event loop (which may be busy drawing, blocked on a terminal
/// that stopped reading, or far behind a burst of input).
///
/// - An E-STOP key is counted by the input thread the moment it is read;
///   the control loop halts while any E-STOP read has not yet been taken in
///   by the console model (`estops_seen`), after which the model's own latch
///   keeps the halt (and its reset ends it, as an operator action).
/// - `halt` is set by a signal (terminate, suspend): the robot halts until
///   it is cleared.
#[derive(Debug, Default)]
pub struct StopLatch {
    estops_read: std::sync::atomic::AtomicU64,
    estops_seen: std::sync::atomic::AtomicU64,
    halt: AtomicBool,
    /// Input from the terminal had to be dropped (the console was far
    /// behind): a release may be among it.
    input_lost: AtomicBool,
    /// Every axis was at rest on the last control step.
    at_rest: AtomicBool,
}

impl StopLatch {
    pub fn new() -> Arc<Self> {
        Arc::new(StopLatch::default())
    }

    /// An E-STOP was read from an input device.
    pub fn estop_read(&self) {
        self.estops_read.fetch_add(1, Ordering::SeqCst);
    }

    /// The E-STOPs read so far, for the console to take in.
    pub fn estops_read(&self) -> u64 {
        self.estops_read.load(Ordering::SeqCst)
    }

    /// The console has taken in the E-STOPs up to `n` (and commands the halt
    /// itself from now on).
    pub fn estops_seen(&self, n: u64) {
        self.estops_seen.fetch_max(n, Ordering::SeqCst);
    }

    pub fn set_halt(&self, halt: bool) {
        self.halt.store(halt, Ordering::SeqCst);
    }

    /// Whether the control loop must halt whatever the command says.
    pub fn halting(&self) -> bool {
        self.halt.load(Ordering::SeqCst)
            || self.estops_read.load(Ordering::SeqCst) > self.estops_seen.load(Ordering::SeqCst)
    }

    /// An E-STOP was read that the console has not taken in yet.
    pub fn estop_pending(&self) -> bool {
        self.estops_read.load(Ordering::SeqCst) > self.estops_seen.load(Ordering::SeqCst)
    }

    /// Input was dropped before the console could take it in.
    pub fn input_lost(&self) {
        self.input_lost.store(true, Ordering::SeqCst);
    }

    /// Whether input was dropped since the last call.
    pub fn take_input_lost(&self) -> bool {
        self.input_lost.swap(false, Ordering::SeqCst)
    }

    pub fn at_rest(&self) -> bool {
        self.at_rest.load(Ordering::SeqCst)
    }
}

impl ControlThread {
    /// Starts `control` stepping every period, handing each report to
    /// `deliver` (false: nobody listens any more). It ends when `stop` is set
    /// or nobody listens, halting the robot first.
    pub fn spawn(
        control: ControlLoop,
        clock: Clock,
        latch: Arc<StopLatch>,
        deliver: impl FnMut(ControlReport) -> bool + Send + 'static,
    ) -> Self {
        Self::spawn_with(control, clock, latch, true, deliver)
    }

    /// As `spawn`; `realtime` asks for real-time scheduling and locked
    /// memory first (`keep_time`).
    pub fn spawn_with(
        control: ControlLoop,
        clock: Clock,
        latch: Arc<StopLatch>,
        realtime: bool,
        deliver: impl FnMut(ControlReport) -> bool + Send + 'static,
    ) -> Self {
        Self::spawn_sourced(control, clock, latch, realtime, |_, c| c, deliver)
    }

    /// As `spawn_with`; every step, `source(now_s, sent)` turns the command
    /// last sent into the one in force (a robot node's gate: lease, stream
    /// and loop ages, its own HOLD), on this thread, before the stops below.
    pub fn spawn_sourced(
        mut control: ControlLoop,
        clock: Clock,
        latch: Arc<StopLatch>,
        realtime: bool,
        mut source: impl FnMut(f64, OperatorCommand) -> OperatorCommand + Send + 'static,
        mut deliver: impl FnMut(ControlReport) -> bool + Send + 'static,
    ) -> Self {
        let command = Arc::new(Mutex::new(OperatorCommand::halt(clock.now_s())));
        let stop = Arc::new(AtomicBool::new(false));
        let (cmd, stop_flag) = (command.clone(), stop.clone());
        let period = Duration::from_secs_f64(control.period_s());
        let handle = std::thread::Builder::new()
            .name("control".into())
            .spawn(move || {
                let timing = if realtime {
                    keep_time()
                } else {
                    Timing::default()
                };
                let mut next = Instant::now();
                let mut halting_since: Option<f64> = None;
                loop {
                    next += period;
                    let now = clock.now_s();
                    let stopping = stop_flag.load(Ordering::Relaxed);
                    let sent = match cmd.lock() {
                        Ok(c) => *c,
                        Err(p) => *p.into_inner(),
                    };
                    let mut command = source(now, sent);
                    if stopping || PANIC_HALT.load(Ordering::Relaxed) || latch.halting() {
                        // Halt, keeping what the command says of the loaded
                        // instrument and of an exchange.
                        command.halt = true;
                        command.disable = true;
                        command.issued_s = now;
                    }
                    let mut report = control.tick(now, &command);
                    report.timing = Some(timing);
                    let at_rest = report.at_rest;
                    latch.at_rest.store(at_rest, Ordering::SeqCst);
                    if !deliver(report) && !stopping {
                        // The console is gone: halt the robot, then end.
                        stop_flag.store(true, Ordering::Relaxed);
                    }
                    if stopping {
                        let since = *halting_since.get_or_insert(now);
                        if at_rest || now - since > 2.0 {
                            break;
                        }
                    }
                    let sleep = next.saturating_duration_since(Instant::now());
                    if sleep.is_zero() {
                        // Fell behind: start the schedule afresh.
                        next = Instant::now();
                    } else {
                        std::thread::sleep(sleep);
                    }
                }
            })
            .expect("the control thread starts");
        ControlThread {
            command,
            stop,
            handle,
        }
    }

    pub fn send(&self, command: OperatorCommand) {
        match self.command.lock() {
            Ok(mut c) => *c = command,
            Err(p) => *p.into_inner() = command,
        }
    }

    /// Halts the robot and waits for the thread to end.
    pub fn shutdown(self) {
        self.stop.store(true, Ordering::Relaxed);
        let _ = self.handle.join();
    }
}

impl super::ControlSeam for ControlThread {
    fn send(&self, command: OperatorCommand) {
        ControlThread::send(self, command)
    }

    fn shutdown(self: Box<Self>) {
        ControlThread::shutdown(*self)
    }
}
