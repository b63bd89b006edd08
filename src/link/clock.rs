//! Real time for the edges: the control loop and the serial link read it;
//! the drive and the simulator are given time, never read it.

use std::time::Instant;

/// A console clock: seconds since the console started.
#[derive(Clone, Copy, Debug)]
pub struct Clock {
    start: Instant,
}

impl Clock {
    pub fn start() -> Self {
        Clock {
            start: Instant::now(),
        }
    }

    pub fn now_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }
}

impl Default for Clock {
    fn default() -> Self {
        Clock::start()
    }
}

/// The real-time priority asked for (SCHED_FIFO, 1 to 99): above the
/// kernel's threaded interrupt handlers' default of 50 would starve them,
/// so just below it.
pub const REALTIME_PRIORITY: u8 = 40;

/// Asks real-time scheduling (SCHED_FIFO) for the calling thread, where
/// the system grants it (root, or CAP_SYS_NICE): the thread then runs
/// ahead of every normal process, as a robot's control loop and its
/// firmware's cycle must. Whether it was granted.
pub fn ask_realtime() -> bool {
    #[cfg(target_os = "linux")]
    {
        use thread_priority::{
            RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue,
            ThreadSchedulePolicy, set_thread_priority_and_policy, thread_native_id,
        };
        ThreadPriorityValue::try_from(REALTIME_PRIORITY).is_ok_and(|p| {
            set_thread_priority_and_policy(
                thread_native_id(),
                ThreadPriority::Crossplatform(p),
                ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
            )
            .is_ok()
        })
    }
    #[cfg(not(target_os = "linux"))]
    false
}
