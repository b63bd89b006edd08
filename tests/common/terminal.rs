//! The real binary in a pseudo-terminal, its screen read through a
//! terminal emulator.

use portable_pty::{CommandBuilder, PtySize, native_pty_system};
use std::io::{Read, Write};
use std::sync::mpsc;
use std::time::{Duration, Instant};

pub const ROWS: u16 = 30;
pub const COLS: u16 = 100;

/// A new folder for one test.
pub fn scratch_dir(what: &str) -> std::path::PathBuf {
    static N: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let n = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let d = std::env::temp_dir().join(format!("roboevi-e2e-{}-{what}-{n}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

pub struct Console {
    /// The console's data folder (its recordings), removed with it.
    pub data: Option<std::path::PathBuf>,
    pub parser: vt100::Parser,
    pub raw: Vec<u8>,
    pub rx: mpsc::Receiver<Vec<u8>>,
    pub writer: Box<dyn Write + Send>,
    pub child: Box<dyn portable_pty::Child + Send + Sync>,
    /// While set, nobody reads the terminal: the console's output backs up
    /// as on a terminal that stopped reading.
    pub paused: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

impl Drop for Console {
    fn drop(&mut self) {
        // A console still running when its test ends (failed, or one that
        // never quits) must not outlive it.
        if matches!(self.child.try_wait(), Ok(None)) {
            let pid = self.console_pid();
            let _ = std::process::Command::new("kill")
                .args(["-KILL", &pid.to_string()])
                .status();
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
        if let Some(d) = &self.data {
            let _ = std::fs::remove_dir_all(d);
        }
    }
}

impl Console {
    /// Starts `sh -c '<roboevi> ARGS; stty -a'` so that the terminal's
    /// settings after the console exits end up on screen.
    pub fn start(args: &str) -> Console {
        let script = format!(
            "\"$0\" {args}; code=$?; echo; echo \"roboevi exited $code\"; stty -a; sleep 1; exit $code"
        );
        let mut cmd = CommandBuilder::new("sh");
        cmd.args(["-c", &script, env!("CARGO_BIN_EXE_roboevi")]);
        // Sessions record by default: into a folder of the test's own.
        let data = scratch_dir("data");
        cmd.env("XDG_DATA_HOME", &data);
        let mut c = Console::spawn(cmd);
        c.data = Some(data);
        c
    }

    /// The console on the robot at `port` (`--key-release repeat`), the
    /// inserted length it asks at start stated as 0 (the firmware
    /// simulator's instrument starts with its tip at the grippers).
    pub fn start_on_robot(port: &str) -> Console {
        let mut c = Console::start(&format!("--key-release repeat --port {port}"));
        c.wait_for("past the grippers?", Duration::from_secs(20));
        c.send(b"0\r");
        c
    }

    /// The console's exit, and after it the terminal's settings the start
    /// script prints (`stty -a`): the screen once both are on it (on a
    /// loaded machine the settings come a moment after the exit line).
    pub fn wait_for_exit(&mut self, timeout: Duration) -> String {
        self.wait_for("roboevi exited", timeout);
        self.wait_for("icanon", timeout)
    }

    /// The binary itself on the terminal, so that it can be killed.
    pub fn start_direct(args: &[&str]) -> Console {
        let mut cmd = CommandBuilder::new(env!("CARGO_BIN_EXE_roboevi"));
        cmd.args(args);
        Console::spawn(cmd)
    }

    pub fn spawn(mut cmd: CommandBuilder) -> Console {
        let pty = native_pty_system()
            .openpty(PtySize {
                rows: ROWS,
                cols: COLS,
                pixel_width: 0,
                pixel_height: 0,
            })
            .expect("a pseudo-terminal");
        cmd.env("TERM", "xterm-256color");
        cmd.env_remove("NO_COLOR");
        let child = pty.slave.spawn_command(cmd).expect("the console starts");
        drop(pty.slave);
        let mut reader = pty.master.try_clone_reader().unwrap();
        let writer = pty.master.take_writer().unwrap();
        let (tx, rx) = mpsc::channel();
        let paused = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let pause = paused.clone();
        std::thread::spawn(move || {
            let mut buf = [0u8; 8192];
            loop {
                if pause.load(std::sync::atomic::Ordering::SeqCst) {
                    std::thread::sleep(Duration::from_millis(10));
                    continue;
                }
                let Ok(n) = reader.read(&mut buf) else { break };
                if n == 0 || tx.send(buf[..n].to_vec()).is_err() {
                    break;
                }
            }
        });
        // Keep the master alive as long as the console runs.
        std::mem::forget(pty.master);
        Console {
            data: None,
            parser: vt100::Parser::new(
                std::num::NonZero::new(ROWS).unwrap(),
                std::num::NonZero::new(COLS).unwrap(),
                0,
            ),
            raw: Vec::new(),
            rx,
            writer,
            child,
            paused,
        }
    }

    /// The console's own process: the child of `sh -c` when started with
    /// `start`, the child itself with `start_direct`.
    pub fn console_pid(&self) -> i32 {
        let sh = self.child.process_id().expect("a process id");
        let children =
            std::fs::read_to_string(format!("/proc/{sh}/task/{sh}/children")).unwrap_or_default();
        match children.split_whitespace().next() {
            Some(pid) => pid.parse().unwrap(),
            None => sh as i32,
        }
    }

    /// Sends `signal` to the console.
    pub fn signal(&self, signal: &str) {
        let pid = self.console_pid();
        let ok = std::process::Command::new("kill")
            .args([&format!("-{signal}"), &pid.to_string()])
            .status()
            .unwrap()
            .success();
        assert!(ok, "kill -{signal} {pid}");
    }

    /// The console's resident memory, kB.
    pub fn rss_kb(&self) -> u64 {
        let status =
            std::fs::read_to_string(format!("/proc/{}/status", self.console_pid())).unwrap();
        status
            .lines()
            .find_map(|l| l.strip_prefix("VmRSS:"))
            .and_then(|v| v.split_whitespace().next())
            .and_then(|v| v.parse().ok())
            .unwrap()
    }

    /// Waits until the number after `label` is `value`.
    pub fn wait_for_number(&mut self, label: &str, value: f64, timeout: Duration) {
        let end = Instant::now() + timeout;
        while self.number_after(label) != value {
            assert!(
                Instant::now() < end,
                "{label} not {value} within {timeout:?}:\n{}",
                self.screen()
            );
            self.pump(Duration::from_millis(20));
        }
    }

    /// The status bar's mode word (the first word on screen).
    pub fn mode(&self) -> String {
        self.screen()
            .split_whitespace()
            .next()
            .unwrap_or_default()
            .to_string()
    }

    /// Waits until the status bar shows `mode`.
    pub fn wait_for_mode(&mut self, mode: &str, timeout: Duration) {
        let end = Instant::now() + timeout;
        while self.mode() != mode {
            assert!(
                Instant::now() < end,
                "mode {mode} not on the status bar within {timeout:?}:\n{}",
                self.screen()
            );
            self.pump(Duration::from_millis(20));
        }
        // The status bar is drawn first: the rest of the frame may still be
        // on its way. Read on until the bottom line is there too.
        while self.bottom_line().trim().is_empty() && Instant::now() < end {
            self.pump(Duration::from_millis(20));
        }
    }

    /// The recordings the console made.
    pub fn recordings(&self) -> Vec<std::path::PathBuf> {
        let Some(d) = &self.data else { return vec![] };
        std::fs::read_dir(d.join("roboevi/recordings"))
            .map(|r| r.flatten().map(|e| e.path()).collect())
            .unwrap_or_default()
    }

    pub fn pump(&mut self, wait: Duration) {
        let end = Instant::now() + wait;
        while let Ok(bytes) = self
            .rx
            .recv_timeout(end.saturating_duration_since(Instant::now()))
        {
            self.parser.process(&bytes);
            self.raw.extend_from_slice(&bytes);
            if Instant::now() >= end {
                break;
            }
        }
    }

    pub fn screen(&self) -> String {
        self.parser.screen().contents()
    }

    /// The terminal's last row, as drawn so far.
    pub fn bottom_line(&self) -> String {
        let screen = self.parser.screen();
        let (rows, cols) = screen.size();
        screen
            .rows(0, cols.get())
            .nth(usize::from(rows.get() - 1))
            .unwrap_or_default()
    }

    pub fn wait_for(&mut self, what: &str, timeout: Duration) -> String {
        let end = Instant::now() + timeout;
        loop {
            self.pump(Duration::from_millis(50));
            let s = self.screen();
            if s.contains(what) {
                return s;
            }
            assert!(
                Instant::now() < end,
                "{what:?} not on screen within {timeout:?}:\n{s}"
            );
        }
    }

    pub fn send(&mut self, bytes: &[u8]) {
        self.writer.write_all(bytes).unwrap();
        self.writer.flush().unwrap();
    }

    /// Holds `key` as a terminal's auto-repeat does: a press every 30 ms.
    pub fn hold_key(&mut self, key: &[u8], duration: Duration) {
        let start = Instant::now();
        while start.elapsed() < duration {
            self.send(key);
            self.pump(Duration::from_millis(30));
        }
    }

    /// Number after `label` on screen, e.g. "depth" -> +12.34.
    pub fn number_after(&self, label: &str) -> f64 {
        let s = self.screen();
        let i = s
            .find(label)
            .unwrap_or_else(|| panic!("{label} not on screen:\n{s}"));
        let rest = s[i + label.len()..].trim_start();
        let n: String = rest
            .chars()
            .take_while(|c| c.is_ascii_digit() || "+-.".contains(*c))
            .collect();
        n.parse()
            .unwrap_or_else(|_| panic!("no number after {label}: {rest:?}"))
    }
}
