//! Session recordings: every message the console's event loop sees (operator
//! input, control reports with telemetry and setpoints), the operator
//! commands (intent), the event log, mode changes and trial events, written
//! as MCAP with JSON messages and JSON Schemas so that Foxglove opens them.
//!
//! Writing happens on its own thread, so that a slow disk never delays the
//! console; the file is flushed at least once a second, and every record is
//! whole once flushed, so a console killed at any point leaves a file that
//! reads up to its last second.

pub mod events;
pub mod export;
pub mod mcap;

use crate::config::Config;
use crate::control::{ControlReport, OperatorCommand};
use crate::input::Input;
use crate::input::pad::PadEvent;
use crate::record::events::LogEntry;
use serde::{Deserialize, Serialize};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, RecvTimeoutError, SyncSender};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// The recorder flushes at least this often.
pub const FLUSH_EVERY: Duration = Duration::from_millis(250);

/// What a recording holds, one channel each.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Topic {
    Session,
    Control,
    Input,
    Pad,
    Command,
    Log,
    Mode,
    Trial,
    Experiment,
}

impl Topic {
    pub const ALL: [Topic; 9] = [
        Topic::Session,
        Topic::Control,
        Topic::Input,
        Topic::Pad,
        Topic::Command,
        Topic::Log,
        Topic::Mode,
        Topic::Trial,
        Topic::Experiment,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Topic::Session => "/session",
            Topic::Control => "/control",
            Topic::Input => "/input",
            Topic::Pad => "/pad",
            Topic::Command => "/command",
            Topic::Log => "/log",
            Topic::Mode => "/mode",
            Topic::Trial => "/trial",
            Topic::Experiment => "/experiment",
        }
    }

    /// The JSON Schema (draft 2020-12) of its messages, derived from the
    /// very types written, nested types inlined (tools that plot fields read
    /// them without resolving references), doc comments as descriptions.
    pub fn schema(self) -> serde_json::Value {
        use crate::record::events::StepEvent;
        use crate::record::events::TrialEvent;
        let settings = schemars::generate::SchemaSettings::draft2020_12().with(|s| {
            s.inline_subschemas = true;
        });
        let g = settings.into_generator();
        let (title, mut schema) = match self {
            Topic::Session => (
                "roboevi.Session",
                g.into_root_schema_for::<Stamped<SessionInfo>>(),
            ),
            Topic::Control => (
                "roboevi.ControlReport",
                g.into_root_schema_for::<ControlReport>(),
            ),
            Topic::Input => (
                "roboevi.Input",
                g.into_root_schema_for::<Stamped<InputBody>>(),
            ),
            Topic::Pad => (
                "roboevi.PadEvent",
                g.into_root_schema_for::<Stamped<PadBody>>(),
            ),
            Topic::Command => (
                "roboevi.OperatorCommand",
                g.into_root_schema_for::<Stamped<CommandBody>>(),
            ),
            Topic::Log => (
                "roboevi.LogEntry",
                g.into_root_schema_for::<Stamped<TextBody>>(),
            ),
            Topic::Mode => (
                "roboevi.Mode",
                g.into_root_schema_for::<Stamped<ModeBody>>(),
            ),
            Topic::Trial => (
                "roboevi.TrialEvent",
                g.into_root_schema_for::<Stamped<EventBody<TrialEvent>>>(),
            ),
            Topic::Experiment => (
                "roboevi.ExperimentStep",
                g.into_root_schema_for::<Stamped<EventBody<StepEvent>>>(),
            ),
        };
        schema.insert("title".into(), title.into());
        schema.to_value()
    }
}

/// What a recording says about itself, on `/session` and as MCAP metadata.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct SessionInfo {
    pub kind: String,
    pub version: String,
    pub protocol_version: u16,
    pub fingerprint: String,
    pub link: String,
    pub started_unix_s: f64,
    pub config_toml: String,
    pub instrument: crate::config::InstrumentProfile,
}

impl SessionInfo {
    pub fn new(kind: &str, config: &Config, link: &str) -> Self {
        SessionInfo {
            kind: kind.into(),
            version: env!("CARGO_PKG_VERSION").into(),
            protocol_version: crate::protocol::PROTOCOL_VERSION,
            fingerprint: format!("{:08X}", crate::protocol::fingerprint()),
            link: link.into(),
            started_unix_s: SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map_or(0.0, |d| d.as_secs_f64()),
            config_toml: config.to_toml(),
            instrument: config.instruments.first().cloned().unwrap_or_else(|| {
                Config::default()
                    .instruments
                    .first()
                    .cloned()
                    .expect("the built-in configuration has an instrument")
            }),
        }
    }

    /// The configuration the session ran with.
    pub fn config(&self) -> Result<Config, String> {
        Config::from_toml(&self.config_toml, "the recording's configuration")
            .map_err(|e| e.to_string())
    }
}

/// A message with its console time.
#[derive(Serialize, schemars::JsonSchema)]
struct Stamped<'a, T: Serialize> {
    /// Console time, seconds since the session started.
    time_s: f64,
    #[serde(flatten)]
    body: &'a T,
}

enum Job {
    /// A message: topic, sequence, log time, JSON.
    Record(Topic, u32, u64, Vec<u8>),
    Close,
}

/// Writes a recording on its own thread.
pub struct Recorder {
    tx: SyncSender<Job>,
    /// Set by the writer thread when it fails.
    failure: std::sync::Arc<std::sync::Mutex<Option<String>>>,
    /// What `problem` last told: the failure, the messages lost, when.
    told: (bool, u64, Option<Instant>),
    handle: Option<std::thread::JoinHandle<Result<(), String>>>,
    path: PathBuf,
    started_unix_ns: u64,
    sequence: u32,
    /// Records the writer could not take (it fell behind or failed).
    pub dropped: u64,
    /// Wait for the writer rather than drop (runs in simulated time, which
    /// make records faster than any disk).
    lossless: bool,
}

/// The header, the session's metadata and every channel, then the session
/// itself, flushed: a recording killed at once still says what it is.
fn start<W: Write + std::io::Seek>(
    out: W,
    session: &SessionInfo,
    started_unix_ns: u64,
) -> Result<mcap::Writer<W>, String> {
    let schemas: Vec<(Topic, String, Vec<u8>)> = Topic::ALL
        .iter()
        .map(|&t| {
            let schema = t.schema();
            let title = schema["title"].as_str().unwrap_or("").to_string();
            (
                t,
                title,
                serde_json::to_vec(&schema).expect("a schema serialises"),
            )
        })
        .collect();
    let channels: Vec<mcap::ChannelSpec> = schemas
        .iter()
        .map(|(t, title, schema)| mcap::ChannelSpec {
            topic: t.name(),
            schema_name: title,
            schema,
        })
        .collect();
    let mut w = mcap::Writer::create(
        out,
        concat!("roboevi ", env!("CARGO_PKG_VERSION")),
        (
            "roboevi.session",
            std::collections::BTreeMap::from([
                ("kind".to_string(), session.kind.clone()),
                ("version".to_string(), session.version.clone()),
                ("link".to_string(), session.link.clone()),
                ("config_toml".to_string(), session.config_toml.clone()),
            ]),
        ),
        &channels,
    )?;
    let body = serde_json::to_vec(&Stamped {
        time_s: 0.0,
        body: session,
    })
    .map_err(|e| format!("cannot record the session: {e}"))?;
    w.message(Topic::Session.name(), 0, started_unix_ns, &body)?;
    w.flush()?;
    Ok(w)
}

impl Recorder {
    /// Creates the file (and its folder) and writes the header, schemas,
    /// channels and the session.
    pub fn create(path: &Path, session: &SessionInfo) -> Result<Recorder, String> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)
                .map_err(|e| format!("cannot create the folder {}: {e}", dir.display()))?;
        }
        let file = File::create_new(path)
            .map_err(|e| format!("cannot create the recording {}: {e}", path.display()))?;
        let started_unix_ns = (session.started_unix_s * 1e9) as u64;
        let out = start(
            BufWriter::with_capacity(256 << 10, file),
            session,
            started_unix_ns,
        )
        .map_err(|e| format!("cannot write the recording {}: {e}", path.display()))?;
        // Bounded: a stuck disk drops records rather than memory growing.
        let (tx, rx) = mpsc::sync_channel::<Job>(16_384);
        let shown = path.display().to_string();
        let failure = std::sync::Arc::new(std::sync::Mutex::new(None));
        let failed = failure.clone();
        let synced = path.to_path_buf();
        let handle = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || {
                let result = write_loop(rx, out, &shown);
                // The writer is gone with the loop; the file is synced here.
                if let Ok(f) = File::open(&synced) {
                    let _ = f.sync_all();
                }
                if let Err(e) = &result {
                    if let Ok(mut f) = failed.lock() {
                        *f = Some(e.clone());
                    }
                }
                result
            })
            .map_err(|e| format!("cannot start the recorder: {e}"))?;
        Ok(Recorder {
            tx,
            failure,
            told: (false, 0, None),
            handle: Some(handle),
            path: path.to_path_buf(),
            started_unix_ns,
            sequence: 1,
            dropped: 0,
            lossless: false,
        })
    }
}

/// The writer thread: writes each message into the current chunk, closes
/// and hands a chunk to the file at least every `FLUSH_EVERY`, and the
/// summary at the end.
fn write_loop<W: Write + std::io::Seek>(
    rx: mpsc::Receiver<Job>,
    mut out: mcap::Writer<W>,
    shown: &str,
) -> Result<(), String> {
    let fail = |e: String| format!("cannot write the recording {shown}: {e}");
    let mut last_flush = Instant::now();
    let mut unflushed = false;
    loop {
        match rx.recv_timeout(FLUSH_EVERY) {
            Ok(Job::Record(topic, sequence, t, data)) => {
                out.message(topic.name(), sequence, t, &data)
                    .map_err(fail)?;
                unflushed = true;
            }
            Ok(Job::Close) | Err(RecvTimeoutError::Disconnected) => {
                return out.finish().map_err(fail);
            }
            Err(RecvTimeoutError::Timeout) => {}
        }
        if last_flush.elapsed() >= FLUSH_EVERY {
            if unflushed {
                out.flush().map_err(fail)?;
                unflushed = false;
            }
            last_flush = Instant::now();
        }
    }
}

impl Recorder {
    /// Never drops a record: writing waits for the disk. Not for a console
    /// in real time, whose loop must not wait.
    pub fn lossless(mut self) -> Self {
        self.lossless = true;
        self
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Queues one message; never blocks.
    pub fn write<T: Serialize>(&mut self, topic: Topic, time_s: f64, body: &T) {
        match serde_json::to_vec(&Stamped { time_s, body }) {
            Ok(data) => self.push(topic, time_s, data),
            Err(_) => self.dropped += 1,
        }
    }

    /// Something new to tell the operator: the writer failed, or messages
    /// were lost since the last time.
    pub fn problem(&mut self) -> Option<String> {
        if self.told.0 {
            return None;
        }
        let failed = self.failure.lock().ok().and_then(|f| f.clone());
        if let Some(e) = failed {
            self.told.0 = true;
            return Some(format!("{e}; the session goes on without it"));
        }
        // Losses at most every few seconds, not on every message.
        let due = self
            .told
            .2
            .is_none_or(|t| t.elapsed() >= Duration::from_secs(5));
        if self.dropped > self.told.1 && due {
            let lost = self.dropped - self.told.1;
            self.told.1 = self.dropped;
            self.told.2 = Some(Instant::now());
            return Some(format!("{lost} messages lost: the disk falls behind"));
        }
        None
    }

    /// A control report: it carries its own time.
    /// A line of the session's log (a robot node's events).
    pub fn write_event(&mut self, time_s: f64, text: &str, fault: bool) {
        let severity = if fault {
            events::Severity::Fault
        } else {
            events::Severity::Info
        };
        self.write(
            Topic::Log,
            time_s,
            &TextBody {
                severity: &severity,
                text,
            },
        );
    }

    pub fn write_report(&mut self, report: &ControlReport) {
        match serde_json::to_vec(report) {
            Ok(data) => self.push(Topic::Control, report.time_s, data),
            Err(_) => self.dropped += 1,
        }
    }

    fn push(&mut self, topic: Topic, time_s: f64, data: Vec<u8>) {
        let log_time = self.started_unix_ns + (time_s.max(0.0) * 1e9) as u64;
        let job = Job::Record(topic, self.sequence, log_time, data);
        self.sequence = self.sequence.wrapping_add(1);
        let sent = if self.lossless {
            self.tx.send(job).is_ok()
        } else {
            self.tx.try_send(job).is_ok()
        };
        if !sent {
            self.dropped += 1;
        }
    }

    /// Writes the trailer and waits for the file to be complete.
    pub fn close(mut self) -> Result<(), String> {
        self.finish()
    }

    fn finish(&mut self) -> Result<(), String> {
        let Some(h) = self.handle.take() else {
            return Ok(());
        };
        let _ = self.tx.send(Job::Close);
        h.join()
            .unwrap_or_else(|_| Err("the recorder thread panicked".into()))
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        let _ = self.finish();
    }
}

#[derive(Serialize, schemars::JsonSchema)]
pub(crate) struct InputBody<'a> {
    pub input: &'a Input,
}
#[derive(Serialize, schemars::JsonSchema)]
pub(crate) struct PadBody<'a> {
    pub event: &'a PadEvent,
}
#[derive(Serialize, schemars::JsonSchema)]
pub(crate) struct CommandBody<'a> {
    pub command: &'a OperatorCommand,
}
#[derive(Serialize, schemars::JsonSchema)]
pub(crate) struct ModeBody {
    /// READY, RUN, HOLD, E-STOP or EXCHANGE.
    pub mode: &'static str,
}
#[derive(Serialize, schemars::JsonSchema)]
pub(crate) struct TextBody<'a> {
    pub severity: &'a crate::record::events::Severity,
    pub text: &'a str,
}

/// A trial's or an experiment step's event.
#[derive(Serialize, schemars::JsonSchema)]
pub(crate) struct EventBody<'a, T> {
    pub event: &'a T,
}

/// One message read back.
#[derive(Clone, Debug, PartialEq)]
pub enum Entry {
    Session(Box<SessionInfo>),
    Control(Box<ControlReport>),
    Input(Input),
    Pad(PadEvent),
    Command(OperatorCommand),
    Log(LogEntry),
    Mode(String),
    Trial(crate::record::events::TrialEvent),
    Experiment(crate::record::events::StepEvent),
}

#[derive(Clone, Debug, PartialEq)]
pub struct Stamp {
    pub time_s: f64,
    pub entry: Entry,
}

/// A recording read back, up to its end or its damage.
#[derive(Clone, Debug)]
pub struct Recording {
    pub path: PathBuf,
    pub session: SessionInfo,
    pub entries: Vec<Stamp>,
    /// Why the reading stopped early: to be told to the user.
    pub damage: Option<String>,
}

#[derive(Deserialize)]
struct Wrapped<T> {
    time_s: f64,
    #[serde(flatten)]
    body: T,
}
#[derive(Deserialize)]
struct InputIn {
    input: Input,
}
#[derive(Deserialize)]
struct PadIn {
    event: PadEvent,
}
#[derive(Deserialize)]
struct CommandIn {
    command: OperatorCommand,
}
#[derive(Deserialize)]
struct ModeIn {
    mode: String,
}
#[derive(Deserialize)]
struct TrialIn {
    event: crate::record::events::TrialEvent,
}
#[derive(Deserialize)]
struct ExperimentIn {
    event: crate::record::events::StepEvent,
}

fn parse<T: for<'de> Deserialize<'de>>(data: &[u8]) -> Result<(f64, T), String> {
    serde_json::from_slice::<Wrapped<T>>(data)
        .map(|w| (w.time_s, w.body))
        .map_err(|e| e.to_string())
}

fn decode(topic: Topic, data: &[u8]) -> Result<Stamp, String> {
    let (time_s, entry) = match topic {
        Topic::Session => {
            parse::<SessionInfo>(data).map(|(t, s)| (t, Entry::Session(Box::new(s))))?
        }
        Topic::Control => {
            // The report carries its own time field; it is the stamp.
            let r: ControlReport = serde_json::from_slice(data).map_err(|e| e.to_string())?;
            let t = r.time_s;
            (t, Entry::Control(Box::new(r)))
        }
        Topic::Input => parse::<InputIn>(data).map(|(t, b)| (t, Entry::Input(b.input)))?,
        Topic::Pad => parse::<PadIn>(data).map(|(t, b)| (t, Entry::Pad(b.event)))?,
        Topic::Command => parse::<CommandIn>(data).map(|(t, b)| (t, Entry::Command(b.command)))?,
        Topic::Log => parse::<LogIn>(data).map(|(t, b)| {
            (
                t,
                Entry::Log(LogEntry {
                    time_s: t,
                    severity: b.severity,
                    text: b.text,
                }),
            )
        })?,
        Topic::Mode => parse::<ModeIn>(data).map(|(t, b)| (t, Entry::Mode(b.mode)))?,
        Topic::Trial => parse::<TrialIn>(data).map(|(t, b)| (t, Entry::Trial(b.event)))?,
        Topic::Experiment => {
            parse::<ExperimentIn>(data).map(|(t, b)| (t, Entry::Experiment(b.event)))?
        }
    };
    Ok(Stamp { time_s, entry })
}

#[derive(Deserialize)]
struct LogIn {
    severity: crate::record::events::Severity,
    text: String,
}

/// A recording read as a stream, one message at a time: what export and
/// the analyses use, so that a recording of any length reads in the memory
/// of one chunk (about 1 MiB) and one message.
pub struct Stream {
    path: PathBuf,
    pub session: SessionInfo,
    reader: mcap::Reader<std::io::BufReader<File>>,
    read: usize,
    last_s: f64,
    bad_messages: usize,
    first_bad: Option<String>,
    damage: Option<mcap::Damage>,
}

impl Stream {
    /// Opens a recording and reads its session. A file that is not a
    /// recording, or has no session, is an error.
    pub fn open(path: &Path) -> Result<Stream, String> {
        let shown = path.display();
        let file =
            File::open(path).map_err(|e| format!("cannot read the recording {shown}: {e}"))?;
        let mut reader = mcap::Reader::new(std::io::BufReader::with_capacity(1 << 16, file));
        // The session is the first message, written with the header.
        let session = loop {
            match reader.next_message() {
                Some(Ok(m)) if m.topic == Topic::Session.name() => {
                    match decode(Topic::Session, &m.data) {
                        Ok(Stamp {
                            entry: Entry::Session(s),
                            ..
                        }) => break *s,
                        _ => {
                            return Err(format!(
                                "{shown} holds no session: its /session message does not parse"
                            ));
                        }
                    }
                }
                Some(Ok(_)) => {}
                Some(Err(mcap::Damage::NotMcap)) => {
                    return Err(format!(
                        "{shown} is not a recording: {}",
                        mcap::Damage::NotMcap
                    ));
                }
                Some(Err(d)) => return Err(format!("{shown} holds no session: {d}")),
                None => {
                    return Err(format!(
                        "{shown} is an MCAP file but not a roboevi recording (no /session)"
                    ));
                }
            }
        };
        Ok(Stream {
            path: path.to_path_buf(),
            session,
            reader,
            read: 0,
            last_s: 0.0,
            bad_messages: 0,
            first_bad: None,
            damage: None,
        })
    }

    /// Why the reading stopped early, or skipped messages, once the stream
    /// is read: to be told to the user.
    pub fn damage(&self) -> Option<String> {
        let skipped = self.first_bad.as_ref().map(|m| {
            format!(
                "damaged: {} message{} skipped, the first: {m}",
                self.bad_messages,
                if self.bad_messages == 1 { "" } else { "s" }
            )
        });
        let d = match (skipped, &self.damage) {
            (Some(s), Some(d)) => Some(format!("{s}; and {d}")),
            (s, d) => s.or(d.as_ref().map(|d| d.to_string())),
        }?;
        Some(format!(
            "{} is {d}; read {} messages, up to {:.2} s",
            self.path.display(),
            self.read,
            self.last_s
        ))
    }
}

/// A place in a stream to come back to.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StreamPosition {
    at: mcap::Position,
    read: usize,
    last_s: f64,
}

impl Stream {
    /// Where the stream is: `seek` there reads the same messages again.
    pub fn position(&self) -> StreamPosition {
        StreamPosition {
            at: self.reader.position(),
            read: self.read,
            last_s: self.last_s,
        }
    }

    /// Reads on from a position this stream gave (one chunk is read again
    /// from the file, no more).
    pub fn seek(&mut self, p: StreamPosition) -> Result<(), String> {
        self.reader
            .seek(p.at)
            .map_err(|d| format!("{} cannot be read again: {d}", self.path.display()))?;
        self.read = p.read;
        self.last_s = p.last_s;
        self.damage = None;
        Ok(())
    }

    /// Console time of the last message, and whether the file was closed,
    /// found without reading the messages (the summary of a closed file,
    /// else its chunks' headers).
    pub fn extent(&mut self) -> (f64, bool) {
        let start = (self.session.started_unix_s * 1e9) as u64;
        let survey = self.reader.survey();
        // Log times are console times truncated to the nanosecond: the
        // last message is no later than its nanosecond's end.
        let end_s = survey
            .end_ns
            .map_or(0.0, |end| (end + 1).saturating_sub(start) as f64 / 1e9);
        (end_s, survey.from_summary)
    }
}

impl Iterator for Stream {
    type Item = Stamp;

    fn next(&mut self) -> Option<Stamp> {
        loop {
            let m = match self.reader.next_message()? {
                Ok(m) => m,
                Err(d) => {
                    self.damage = Some(d);
                    return None;
                }
            };
            // A channel of another writer is not ours to read.
            let Some(topic) = Topic::ALL.into_iter().find(|t| t.name() == m.topic) else {
                continue;
            };
            match decode(topic, &m.data) {
                // A second session (none is written) is not a message.
                Ok(Stamp {
                    entry: Entry::Session(_),
                    ..
                }) => {}
                Ok(stamp) => {
                    self.read += 1;
                    self.last_s = stamp.time_s;
                    return Some(stamp);
                }
                Err(e) => {
                    // One message that does not parse (a value that was not
                    // a number, written as null) costs only itself.
                    self.bad_messages += 1;
                    if self.first_bad.is_none() {
                        self.first_bad = Some(format!(
                            "message {} on {} does not parse ({e})",
                            self.read + self.bad_messages,
                            topic.name()
                        ));
                    }
                }
            }
        }
    }
}

impl Recording {
    /// Reads a whole recording into memory (replay and the trials use it;
    /// export and the analyses stream). A file that is not a recording, or
    /// has no session, is an error; a damaged or cut one reads up to the
    /// damage, which `damage` describes.
    pub fn read(path: &Path) -> Result<Recording, String> {
        let mut stream = Stream::open(path)?;
        let entries: Vec<Stamp> = stream.by_ref().collect();
        Ok(Recording {
            path: path.to_path_buf(),
            session: stream.session.clone(),
            damage: stream.damage(),
            entries,
        })
    }

    pub fn controls(&self) -> impl Iterator<Item = &ControlReport> {
        self.entries.iter().filter_map(|e| match &e.entry {
            Entry::Control(r) => Some(r.as_ref()),
            _ => None,
        })
    }

    /// Console time of the last message.
    pub fn end_s(&self) -> f64 {
        self.entries.last().map_or(0.0, |e| e.time_s)
    }
}

/// Where recordings go unless told otherwise: the user's data directory
/// (`$XDG_DATA_HOME` or `~/.local/share` on Linux, `~/Library/Application
/// Support` on macOS, the roaming AppData on Windows).
pub fn default_dir() -> Result<PathBuf, String> {
    let base = directories::BaseDirs::new()
        .ok_or("no data directory (no home directory is known): set HOME, or pass --record-dir")?;
    Ok(base.data_dir().join("roboevi").join("recordings"))
}

/// `session-2026-12-14T18-20-51Z.mcap`: sorts by start time.
pub fn file_name(prefix: &str, unix_s: f64) -> String {
    format!("{prefix}-{}.mcap", utc_stamp(unix_s).replace(':', "-"))
}

/// ISO 8601 UTC, to the second.
pub fn utc_stamp(unix_s: f64) -> String {
    let secs = if unix_s.is_finite() {
        unix_s.max(0.0) as i64
    } else {
        0
    };
    jiff::Timestamp::from_second(secs)
        .unwrap_or(jiff::Timestamp::UNIX_EPOCH)
        .strftime("%Y-%m-%dT%H:%M:%SZ")
        .to_string()
}

#[cfg(test)]
mod tests;
