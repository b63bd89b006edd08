//! The check's wire to a serial port: a reader thread timestamps what
//! arrives at the wall clock; writes go out from the check's own thread.

use super::Wire;
use std::io::{Read, Write};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

type Chunk = Result<(f64, Vec<u8>), String>;

pub struct PortWire {
    port: Box<dyn serialport::SerialPort>,
    from_port: Receiver<Chunk>,
    started: Instant,
    failed: Option<String>,
}

impl PortWire {
    pub fn open(path: &str, baud: u32) -> Result<PortWire, String> {
        if baud == 1200 {
            return Err("1200 baud would reboot an RP2040 into its bootloader; USB serial ignores the rate, so use any other (default 115200)".into());
        }
        let mut port = serialport::new(path, baud)
            .timeout(Duration::from_millis(50))
            .open()
            .map_err(|e| format!("cannot open {path}: {e}"))?;
        let _ = port.write_data_terminal_ready(true);
        let mut reader = port
            .try_clone()
            .map_err(|e| format!("cannot open {path} for reading: {e}"))?;
        let _ = reader.set_timeout(Duration::from_millis(2));
        let started = Instant::now();
        let (tx, from_port) = mpsc::channel();
        std::thread::Builder::new()
            .name("check read".into())
            .spawn(move || {
                let mut buf = [0u8; 1024];
                loop {
                    let sent = match reader.read(&mut buf) {
                        Ok(0) => tx.send(Err("the port closed".into())),
                        Ok(n) => tx.send(Ok((started.elapsed().as_secs_f64(), buf[..n].to_vec()))),
                        Err(e) if e.kind() == std::io::ErrorKind::TimedOut => continue,
                        Err(e) => tx.send(Err(format!("the port failed: {e}"))),
                    };
                    if sent.is_err() {
                        return;
                    }
                }
            })
            .map_err(|e| format!("cannot start the reading thread: {e}"))?;
        Ok(PortWire {
            port,
            from_port,
            started,
            failed: None,
        })
    }
}

impl Wire for PortWire {
    fn now_s(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }

    fn send(&mut self, bytes: &[u8]) -> Result<(), String> {
        self.port
            .write_all(bytes)
            .map_err(|e| format!("cannot write to the port: {e}"))
    }

    fn wait(&mut self, dt_s: f64) -> Result<Vec<(f64, Vec<u8>)>, String> {
        if let Some(e) = &self.failed {
            return Err(e.clone());
        }
        let until = Instant::now() + Duration::from_secs_f64(dt_s.max(0.0));
        let mut out = Vec::new();
        loop {
            let left = until.saturating_duration_since(Instant::now());
            match self.from_port.recv_timeout(left) {
                Ok(Ok(chunk)) => out.push(chunk),
                Ok(Err(e)) => {
                    self.failed = Some(e);
                    break;
                }
                Err(RecvTimeoutError::Timeout) => break,
                Err(RecvTimeoutError::Disconnected) => {
                    self.failed = Some("the port's reading thread ended".into());
                    break;
                }
            }
            if left.is_zero() {
                break;
            }
        }
        // What came before a failure is still delivered; the failure with
        // the next wait.
        if out.is_empty()
            && let Some(e) = &self.failed
        {
            return Err(e.clone());
        }
        Ok(out)
    }
}
