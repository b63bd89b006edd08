//! Recordings as MCAP (https://mcap.dev/spec), written and read with
//! Foxglove's `mcap` crate: messages in LZ4 chunks with CRCs, a chunk
//! closed at least every quarter second (when the recorder flushes), and,
//! when the recording is closed, the summary (schemas, channels, chunk
//! indexes, statistics) that lets tools seek. A file cut anywhere, by a
//! kill or a full disk, is valid up to its last whole chunk.
//!
//! Reading streams the file: one chunk at a time is held in memory, never
//! the whole file. A reader says where and why a file stopped before its
//! end.

use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::io::{Read, Seek, Write};

use mcap::McapError;
use mcap::records::{MessageHeader, Record};
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};

/// A record (or a chunk's content) larger than this is taken for damage,
/// not data: the recorder's chunks are about 1 MiB.
const MAX_RECORD: usize = 64 << 20;

/// Uncompressed size at which the writer closes a chunk even before the
/// next flush is due.
const CHUNK_BYTES: u64 = 1 << 20;

/// One channel: its topic, and the JSON Schema of its messages.
pub struct ChannelSpec<'a> {
    pub topic: &'a str,
    pub schema_name: &'a str,
    pub schema: &'a [u8],
}

/// Writes a recording: JSON messages on JSON Schema channels.
pub struct Writer<W: Write + Seek> {
    inner: mcap::Writer<W>,
    channels: HashMap<String, u16>,
}

/// The I/O error's own words (a full disk says so), else the crate's.
fn failed(e: McapError) -> String {
    match e {
        McapError::Io(e) => e.to_string(),
        e => e.to_string(),
    }
}

impl<W: Write + Seek> Writer<W> {
    /// Writes the header, the metadata record and every channel.
    pub fn create(
        out: W,
        library: &str,
        metadata: (&str, BTreeMap<String, String>),
        channels: &[ChannelSpec],
    ) -> Result<Self, String> {
        let mut inner = mcap::WriteOptions::new()
            .library(library)
            .compression(Some(mcap::Compression::Lz4))
            .chunk_size(Some(CHUNK_BYTES))
            // Each chunk is built in memory and written whole: the file
            // always ends at a record boundary once a flush is done.
            .disable_seeking(true)
            .create(out)
            .map_err(failed)?;
        inner
            .write_metadata(&mcap::records::Metadata {
                name: metadata.0.into(),
                metadata: metadata.1,
            })
            .map_err(failed)?;
        let mut ids = HashMap::new();
        for c in channels {
            let schema = inner
                .add_schema(c.schema_name, "jsonschema", c.schema)
                .map_err(failed)?;
            let id = inner
                .add_channel(schema, c.topic, "json", &BTreeMap::new())
                .map_err(failed)?;
            ids.insert(c.topic.to_string(), id);
        }
        Ok(Writer {
            inner,
            channels: ids,
        })
    }

    pub fn message(
        &mut self,
        topic: &str,
        sequence: u32,
        log_time_ns: u64,
        data: &[u8],
    ) -> Result<(), String> {
        let channel_id = *self
            .channels
            .get(topic)
            .ok_or_else(|| format!("no channel {topic}"))?;
        self.inner
            .write_to_known_channel(
                &MessageHeader {
                    channel_id,
                    sequence,
                    log_time: log_time_ns,
                    publish_time: log_time_ns,
                },
                data,
            )
            .map_err(failed)
    }

    /// Closes the current chunk and hands everything to the file: what is
    /// written so far reads whole even if nothing more ever is.
    pub fn flush(&mut self) -> Result<(), String> {
        self.inner.flush().map_err(failed)
    }

    /// Writes the last chunk, the summary and the footer.
    pub fn finish(&mut self) -> Result<(), String> {
        self.inner.finish().map(|_| ()).map_err(failed)
    }
}

/// Why reading stopped before the end of a whole file.
#[derive(Clone, Debug, PartialEq)]
pub enum Damage {
    NotMcap,
    /// The file ends between two records, before its summary and footer:
    /// a recorder that was killed (or whose disk filled) after a flush.
    Unclosed {
        at_byte: u64,
    },
    /// The file ends inside a record: a recorder stopped while writing.
    Truncated {
        at_byte: u64,
    },
    /// A record does not make sense (a bad CRC, a length beyond the file).
    Corrupt {
        at_byte: Option<u64>,
        why: String,
    },
}

impl fmt::Display for Damage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Damage::NotMcap => {
                f.write_str("not an MCAP file (its first 8 bytes are not the MCAP magic)")
            }
            Damage::Unclosed { at_byte } => write!(
                f,
                "not closed: it ends after byte {at_byte}, between two records, without its summary and footer (the recorder was killed?)"
            ),
            Damage::Truncated { at_byte } => write!(
                f,
                "truncated inside the record at byte {at_byte} (the recorder was stopped while writing?)"
            ),
            Damage::Corrupt {
                at_byte: Some(at),
                why,
            } => write!(f, "damaged at byte {at}: {why}"),
            Damage::Corrupt { at_byte: None, why } => write!(f, "damaged: {why}"),
        }
    }
}

/// A message read back: its channel's topic, log time and JSON.
#[derive(Clone, Debug, PartialEq)]
pub struct Message {
    pub topic: String,
    pub log_time_ns: u64,
    pub data: Vec<u8>,
}

/// Reads messages from the start of a file, one chunk in memory at a time.
pub struct Reader<R: Read + Seek> {
    source: R,
    linear: LinearReader,
    topics: HashMap<u16, String>,
    /// The messages of the chunk being read.
    queue: std::collections::VecDeque<Message>,
    /// The file was read to its closing footer and magic.
    pub closed: bool,
    done: bool,
    /// File offset of the next top-level record `linear` hands out.
    next_at: u64,
    /// Where the messages being handed out come from, and how many of
    /// them were.
    here: Position,
    /// Damage found out of turn (by `survey`), told by the next read.
    late: Option<Damage>,
    /// The furthest record offset read: positions up to it can be sought.
    furthest: u64,
}

/// A place in a file to read on from: a top-level record (a chunk or a
/// message) and the messages of it already read.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Position {
    pub record_at: u64,
    pub skip: usize,
}

/// What a file holds, seen without reading its messages: from the summary
/// of a closed file, else from the headers of its chunks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Survey {
    /// Log time of the last message, ns (none: no message).
    pub end_ns: Option<u64>,
    /// Told by a summary (a closed file), not found by a scan.
    pub from_summary: bool,
}

/// A file's summary, read through its footer (None: no summary, a file
/// cut or never closed).
fn summary<R: Read + Seek>(source: &mut R) -> Option<mcap::Summary> {
    use mcap::sans_io::summary_reader::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};
    let size = source.seek(std::io::SeekFrom::End(0)).ok()?;
    let mut r = SummaryReader::new_with_options(
        SummaryReaderOptions::default()
            .with_file_size(size)
            .with_record_length_limit(MAX_RECORD),
    );
    while let Some(event) = r.next_event() {
        match event.ok()? {
            SummaryReadEvent::SeekRequest(to) => {
                let at = source.seek(to).ok()?;
                r.notify_seeked(at);
            }
            SummaryReadEvent::ReadRequest(need) => {
                let buf = r.insert(need.min(1 << 20));
                let n = source.read(buf).ok()?;
                r.notify_read(n);
            }
        }
    }
    r.finish()
}

/// Chunks come out whole and are opened here: the crate's own streaming
/// decompression (0.24) spins forever on a corrupt LZ4 chunk, so a damaged
/// file would hang whatever reads it.
fn options() -> LinearReaderOptions {
    LinearReaderOptions::default()
        .with_emit_chunks(true)
        .with_record_length_limit(MAX_RECORD)
}

/// A chunk's records: decompressed within the size it declares, its CRC
/// checked before any record is believed.
fn open_chunk(header: &mcap::records::ChunkHeader, data: &[u8]) -> Result<Vec<u8>, String> {
    let size = usize::try_from(header.uncompressed_size)
        .ok()
        .filter(|&n| n <= MAX_RECORD)
        .ok_or_else(|| format!("a chunk claims {} bytes", header.uncompressed_size))?;
    let records = match header.compression.as_str() {
        "" => data.to_vec(),
        "lz4" => {
            let mut out = Vec::with_capacity(size);
            lz4_flex::frame::FrameDecoder::new(data)
                .take(size as u64 + 1)
                .read_to_end(&mut out)
                .map_err(|e| format!("its LZ4 chunk does not decompress: {e}"))?;
            out
        }
        "zstd" => zstd::bulk::decompress(data, size)
            .map_err(|e| format!("its zstd chunk does not decompress: {e}"))?,
        other => {
            return Err(format!(
                "a chunk is compressed with {other:?}, which is not read"
            ));
        }
    };
    if records.len() != size {
        return Err(format!(
            "a chunk holds {} bytes where it claims {size}",
            records.len()
        ));
    }
    if header.uncompressed_crc != 0 && crc32fast::hash(&records) != header.uncompressed_crc {
        return Err("a chunk's CRC does not match its content".into());
    }
    Ok(records)
}

/// Reads what `linear` asks for from `source` (0 bytes tell it the end).
fn feed<R: Read>(source: &mut R, linear: &mut LinearReader, need: usize) -> std::io::Result<()> {
    let buf = linear.insert(need.min(1 << 20));
    let n = loop {
        match source.read(buf) {
            Ok(n) => break n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => {
                linear.notify_read(0);
                return Err(e);
            }
        }
    };
    linear.notify_read(n);
    Ok(())
}

/// A record, at the top level or inside a chunk: a channel is learnt, a
/// message on a known channel is returned; a channel this reader has not
/// seen is not ours.
fn learn(topics: &mut HashMap<u16, String>, record: Record) -> Option<Message> {
    match record {
        Record::Channel(c) => {
            topics.insert(c.id, c.topic.clone());
            None
        }
        Record::Message { header, data } => Some(Message {
            topic: topics.get(&header.channel_id)?.clone(),
            log_time_ns: header.log_time,
            data: data.into_owned(),
        }),
        _ => None,
    }
}

/// One turn of the reader, owned.
enum Step {
    Read(usize),
    Message(Message),
    Chunk(Result<Vec<u8>, String>),
    Other,
    End,
    Fail(McapError),
}

impl<R: Read + Seek> Reader<R> {
    pub fn new(source: R) -> Self {
        Reader {
            source,
            linear: LinearReader::new_with_options(options()),
            topics: HashMap::new(),
            queue: std::collections::VecDeque::new(),
            closed: false,
            done: false,
            next_at: 8,
            here: Position {
                record_at: 8,
                skip: 0,
            },
            late: None,
            furthest: 8,
        }
    }

    /// Where reading would go on: `seek` there later reads the same
    /// messages again.
    pub fn position(&self) -> Position {
        if self.queue.is_empty() {
            Position {
                record_at: self.next_at,
                skip: 0,
            }
        } else {
            self.here
        }
    }

    /// Reads on from a position this reader gave (it knows the channels
    /// declared before it). Damage after it is found again.
    pub fn seek(&mut self, p: Position) -> Result<(), Damage> {
        if p.record_at > self.furthest {
            return Err(Damage::Corrupt {
                at_byte: None,
                why: format!("byte {} is not read yet", p.record_at),
            });
        }
        self.source
            .seek(std::io::SeekFrom::Start(p.record_at))
            .map_err(|e| Damage::Corrupt {
                at_byte: None,
                why: format!("cannot read it: {e}"),
            })?;
        self.linear = LinearReader::new_with_options(options().with_skip_start_magic(true));
        self.queue.clear();
        self.closed = false;
        self.done = false;
        self.late = None;
        self.next_at = p.record_at;
        self.here = Position {
            record_at: p.record_at,
            skip: 0,
        };
        for _ in 0..p.skip {
            match self.next_message() {
                Some(Ok(_)) => {}
                Some(Err(d)) => return Err(d),
                None => break,
            }
        }
        Ok(())
    }

    /// The end of the file's messages, without reading them: the summary's
    /// statistics where the file has them, else the chunks' headers (each
    /// chunk read from disk, none decompressed) up to the first damage.
    /// Reading goes on where it was.
    pub fn survey(&mut self) -> Survey {
        let back = self.position();
        let survey = match summary(&mut self.source).and_then(|s| s.stats) {
            Some(stats) => Survey {
                end_ns: (stats.message_count > 0).then_some(stats.message_end_time),
                from_summary: true,
            },
            None => Survey {
                end_ns: self.scan_end_ns(),
                from_summary: false,
            },
        };
        if let Err(d) = self.seek(back) {
            // Read before without fault, so unlikely; told on the next read.
            self.queue.clear();
            self.done = true;
            self.late = Some(d);
        }
        survey
    }

    /// The latest log time in the headers of the top-level records.
    fn scan_end_ns(&mut self) -> Option<u64> {
        self.source.rewind().ok()?;
        let mut linear = LinearReader::new_with_options(
            LinearReaderOptions::default()
                .with_emit_chunks(true)
                .with_skip_end_magic(true)
                .with_record_length_limit(MAX_RECORD),
        );
        let mut end: Option<u64> = None;
        loop {
            let need = match linear.next_event() {
                None => return end,
                Some(Ok(LinearReadEvent::Record { opcode, data })) => {
                    let t = match mcap::parse_record(opcode, data) {
                        Ok(Record::Chunk { header, .. }) if header.message_end_time > 0 => {
                            Some(header.message_end_time)
                        }
                        Ok(Record::Message { header, .. }) => Some(header.log_time),
                        _ => None,
                    };
                    end = end.max(t);
                    continue;
                }
                Some(Ok(LinearReadEvent::ReadRequest(need))) => need,
                Some(Err(_)) => return end,
            };
            if feed(&mut self.source, &mut linear, need).is_err() {
                return end;
            }
        }
    }

    /// The next message, or why the file ends here. None at the end of a
    /// closed file.
    pub fn next_message(&mut self) -> Option<Result<Message, Damage>> {
        loop {
            if let Some(m) = self.queue.pop_front() {
                self.here.skip += 1;
                return Some(Ok(m));
            }
            if self.done {
                return self.late.take().map(Err);
            }
            let step = match self.linear.next_event() {
                None => Step::End,
                Some(Err(e)) => Step::Fail(e),
                Some(Ok(LinearReadEvent::ReadRequest(need))) => Step::Read(need),
                Some(Ok(LinearReadEvent::Record { opcode, data })) => {
                    let at = self.next_at;
                    // Reading on from the footer reads it and the closing
                    // magic again; from past it, the magic would be taken
                    // for a record.
                    if opcode != mcap::records::op::FOOTER {
                        self.next_at += 9 + data.len() as u64;
                    }
                    self.furthest = self.furthest.max(self.next_at);
                    self.here = Position {
                        record_at: at,
                        skip: 0,
                    };
                    match mcap::parse_record(opcode, data) {
                        Ok(Record::Chunk { header, data }) => {
                            Step::Chunk(open_chunk(&header, &data))
                        }
                        Ok(r) => learn(&mut self.topics, r).map_or(Step::Other, Step::Message),
                        Err(e) => Step::Fail(e),
                    }
                }
            };
            match step {
                Step::Read(need) => {
                    if let Err(e) = feed(&mut self.source, &mut self.linear, need) {
                        self.done = true;
                        return Some(Err(Damage::Corrupt {
                            at_byte: None,
                            why: format!("cannot read it: {e}"),
                        }));
                    }
                }
                Step::Message(m) => return Some(Ok(m)),
                Step::Chunk(Ok(records)) => {
                    if let Err(e) = self.read_chunk(&records) {
                        self.done = true;
                        return Some(Err(e));
                    }
                }
                Step::Chunk(Err(why)) => {
                    self.done = true;
                    return Some(Err(Damage::Corrupt { at_byte: None, why }));
                }
                Step::Other => {}
                // The reader ends without an error only after the footer
                // and the closing magic.
                Step::End => {
                    self.done = true;
                    self.closed = true;
                }
                Step::Fail(e) => {
                    self.done = true;
                    return Some(Err(self.damage(e)));
                }
            }
        }
    }

    /// Queues the messages of a chunk (and learns its channels). Any
    /// record that does not parse damages the chunk: none of its messages
    /// is believed.
    fn read_chunk(&mut self, records: &[u8]) -> Result<(), Damage> {
        let mut messages = Vec::new();
        for r in mcap::read::LinearReader::sans_magic(records) {
            match r {
                Ok(r) => messages.extend(learn(&mut self.topics, r)),
                Err(e) => {
                    return Err(Damage::Corrupt {
                        at_byte: None,
                        why: format!("a chunk's records do not parse: {e}"),
                    });
                }
            }
        }
        self.queue.extend(messages);
        Ok(())
    }

    /// What an error means, with a second look at the file's structure
    /// (its top-level records, not opened) for where it ends.
    fn damage(&mut self, e: McapError) -> Damage {
        match e {
            McapError::BadMagic => return Damage::NotMcap,
            McapError::Io(e) => {
                return Damage::Corrupt {
                    at_byte: None,
                    why: format!("cannot read it: {e}"),
                };
            }
            _ => {}
        }
        let (at, clean) = self.structure();
        match e {
            McapError::UnexpectedEof if clean => Damage::Unclosed { at_byte: at },
            McapError::UnexpectedEof => Damage::Truncated { at_byte: at },
            e if clean => Damage::Corrupt {
                at_byte: None,
                why: e.to_string(),
            },
            e => Damage::Corrupt {
                at_byte: Some(at),
                why: e.to_string(),
            },
        }
    }

    /// The end of the last whole top-level record, and whether the file
    /// ends there.
    fn structure(&mut self) -> (u64, bool) {
        if self.source.rewind().is_err() {
            return (0, false);
        }
        let mut linear = LinearReader::new_with_options(
            LinearReaderOptions::default()
                .with_emit_chunks(true)
                .with_skip_end_magic(true)
                .with_record_length_limit(MAX_RECORD),
        );
        let mut at = 8u64;
        loop {
            let need = match linear.next_event() {
                None => return (at, true),
                Some(Ok(LinearReadEvent::Record { data, .. })) => {
                    at += 9 + data.len() as u64;
                    continue;
                }
                Some(Ok(LinearReadEvent::ReadRequest(need))) => need,
                Some(Err(_)) => return (at, false),
            };
            if feed(&mut self.source, &mut linear, need).is_err() {
                return (at, false);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;

    fn file(messages: usize, flush_every: usize) -> Vec<u8> {
        let mut out = Cursor::new(Vec::new());
        let mut w = Writer::create(
            &mut out,
            "test",
            ("meta", BTreeMap::from([("k".to_string(), "v".to_string())])),
            &[ChannelSpec {
                topic: "/a",
                schema_name: "A",
                schema: b"{}",
            }],
        )
        .unwrap();
        for i in 0..messages {
            w.message(
                "/a",
                i as u32,
                i as u64,
                format!("{{\"i\":{i}}}").as_bytes(),
            )
            .unwrap();
            if (i + 1) % flush_every == 0 {
                w.flush().unwrap();
            }
        }
        w.finish().unwrap();
        drop(w);
        out.into_inner()
    }

    fn read_all(bytes: &[u8]) -> (Vec<Message>, Option<Damage>, bool) {
        let mut r = Reader::new(Cursor::new(bytes));
        let mut out = Vec::new();
        let mut damage = None;
        while let Some(m) = r.next_message() {
            match m {
                Ok(m) => out.push(m),
                Err(d) => damage = Some(d),
            }
        }
        (out, damage, r.closed)
    }

    #[test]
    fn a_closed_file_reads_whole_with_its_summary() {
        let b = file(50, 10);
        let (m, damage, closed) = read_all(&b);
        assert_eq!(damage, None);
        assert!(closed);
        assert_eq!(m.len(), 50);
        assert_eq!(m[7].topic, "/a");
        assert_eq!(m[7].data, b"{\"i\":7}");
        let summary = mcap::Summary::read(&b).unwrap().expect("a summary");
        assert_eq!(summary.stats.unwrap().message_count, 50);
        assert_eq!(summary.chunk_indexes.len(), 5);
    }

    /// Cut anywhere, a file reads every message of its whole chunks and
    /// says where it ends; between two chunks it is "not closed".
    #[test]
    fn every_cut_reads_the_whole_chunks_before_it() {
        let b = file(40, 10);
        let whole = read_all(&b).0;
        for cut in (8..b.len()).step_by(7) {
            let (m, damage, closed) = read_all(&b[..cut]);
            assert!(!closed, "cut at {cut}");
            assert!(
                m.len() <= 40 && m.len() % 10 == 0,
                "cut at {cut}: {}",
                m.len()
            );
            assert_eq!(m[..], whole[..m.len()], "cut at {cut}");
            match damage {
                Some(Damage::Unclosed { at_byte }) | Some(Damage::Truncated { at_byte }) => {
                    assert!(at_byte <= cut as u64, "cut at {cut}: {at_byte}")
                }
                d => panic!("cut at {cut}: {d:?}"),
            }
        }
    }

    #[test]
    fn a_cut_between_records_is_told_apart_from_one_inside() {
        let b = file(20, 10);
        // The end of the data: the second chunk's end, found by reading
        // the structure of a copy with a byte more cut off each time.
        let mut r = Reader::new(Cursor::new(&b[..]));
        let (end_of_records, clean) = r.structure();
        assert!(clean);
        assert_eq!(end_of_records, b.len() as u64 - 8, "all but the end magic");
        let (_, damage, _) = read_all(&b[..b.len() - 8]);
        assert!(
            matches!(damage, Some(Damage::Unclosed { .. })),
            "{damage:?}"
        );
        let (_, damage, _) = read_all(&b[..b.len() - 9]);
        assert!(
            matches!(damage, Some(Damage::Truncated { .. })),
            "{damage:?}"
        );
    }

    #[test]
    fn garbage_is_damage_and_a_foreign_file_is_not_mcap() {
        let mut b = file(30, 10);
        // A byte of the second chunk's compressed records: its CRC fails.
        let at = b.len() / 2;
        b[at] ^= 0xFF;
        let (m, damage, _) = read_all(&b);
        assert!(m.len() < 30, "{}", m.len());
        assert!(matches!(damage, Some(Damage::Corrupt { .. })), "{damage:?}");
        let (m, damage, _) = read_all(b"PK\x03\x04 not an mcap file");
        assert!(m.is_empty());
        assert_eq!(damage, Some(Damage::NotMcap));
        let (_, damage, _) = read_all(&[0u8; 4096]);
        assert_eq!(damage, Some(Damage::NotMcap));
    }

    /// Bytes flipped anywhere: every read ends (a corrupt chunk once made
    /// the reader spin), with the messages before the damage.
    #[test]
    fn any_flipped_byte_ends_the_read() {
        let b = file(30, 10);
        let whole = read_all(&b).0;
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        for _ in 0..3000 {
            let mut c = b.clone();
            for _ in 0..(1 + x % 3) {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                let at = (x % c.len() as u64) as usize;
                c[at] ^= (x >> 40) as u8 | 1;
            }
            let (m, damage, closed) = read_all(&c);
            assert!(m.len() <= whole.len());
            assert!(closed || damage.is_some());
        }
    }

    /// Every message read with the position before it; the end as read.
    fn read_positions(bytes: &[u8]) -> (Vec<(Position, Message)>, Option<Damage>, bool) {
        let mut r = Reader::new(Cursor::new(bytes));
        let mut out = Vec::new();
        loop {
            let p = r.position();
            match r.next_message() {
                Some(Ok(m)) => out.push((p, m)),
                Some(Err(d)) => return (out, Some(d), r.closed),
                None => return (out, None, r.closed),
            }
        }
    }

    /// From any position a reader gave, seeking reads the same messages to
    /// the same end (closed, or the same damage) as reading on did, in a
    /// whole file, a cut one and one whose footer is the last record read.
    #[test]
    fn seeking_to_a_position_reads_on_as_before() {
        let b = file(40, 10);
        for bytes in [&b[..], &b[..b.len() * 3 / 4], &b[..b.len() - 8]] {
            let (all, end, closed) = read_positions(bytes);
            assert!(all.len() >= 20, "{}", all.len());
            let mut r = Reader::new(Cursor::new(bytes));
            while let Some(Ok(_)) = r.next_message() {}
            let at_end = r.position();
            // Backwards, so each seek goes against the reader's way.
            for i in (0..=all.len()).rev() {
                r.seek(all.get(i).map_or(at_end, |a| a.0)).unwrap();
                let mut rest = Vec::new();
                let mut d = None;
                while let Some(m) = r.next_message() {
                    match m {
                        Ok(m) => rest.push(m),
                        Err(e) => d = Some(e),
                    }
                }
                let want: Vec<Message> = all[i..].iter().map(|(_, m)| m.clone()).collect();
                assert_eq!(rest, want, "from message {i} of {}", bytes.len());
                assert_eq!(
                    (d.is_some(), r.closed),
                    (end.is_some(), closed),
                    "from message {i}"
                );
            }
        }
        // A place not read yet is refused, not guessed.
        let mut r = Reader::new(Cursor::new(&b[..]));
        assert!(
            r.seek(Position {
                record_at: 500,
                skip: 0
            })
            .is_err()
        );
    }

    /// The end of the messages: from the summary when the file is closed,
    /// from the chunks' headers when it is cut, and reading goes on where
    /// it was.
    #[test]
    fn a_survey_finds_the_end_and_leaves_the_reading_where_it_was() {
        let b = file(40, 10);
        let mut r = Reader::new(Cursor::new(&b[..]));
        for _ in 0..15 {
            r.next_message().unwrap().unwrap();
        }
        assert_eq!(
            r.survey(),
            Survey {
                end_ns: Some(39),
                from_summary: true
            }
        );
        let m = r.next_message().unwrap().unwrap();
        assert_eq!(m.data, b"{\"i\":15}");
        // Cut inside its third chunk: two whole chunks, messages 0 to 19.
        let (all, _, _) = read_positions(&b);
        let third = all[21].0.record_at as usize;
        let mut r = Reader::new(Cursor::new(&b[..third + 20]));
        assert_eq!(
            r.survey(),
            Survey {
                end_ns: Some(19),
                from_summary: false
            }
        );
        assert_eq!(r.next_message().unwrap().unwrap().data, b"{\"i\":0}");
        assert_eq!(
            Reader::new(Cursor::new(&b[..40])).survey().end_ns,
            None,
            "no message yet"
        );
    }

    /// Files of other writers: zstd chunks (the official writers' default)
    /// and uncompressed ones read as LZ4 ones do.
    #[test]
    fn zstd_and_uncompressed_chunks_read() {
        for compression in [Some(mcap::Compression::Zstd), None] {
            let mut out = Cursor::new(Vec::new());
            let mut w = mcap::WriteOptions::new()
                .compression(compression)
                .chunk_size(Some(256))
                .create(&mut out)
                .unwrap();
            let schema = w.add_schema("A", "jsonschema", b"{}").unwrap();
            let ch = w
                .add_channel(schema, "/a", "json", &BTreeMap::new())
                .unwrap();
            for i in 0..100u32 {
                w.write_to_known_channel(
                    &MessageHeader {
                        channel_id: ch,
                        sequence: i,
                        log_time: u64::from(i),
                        publish_time: u64::from(i),
                    },
                    format!("{{\"i\":{i}}}").as_bytes(),
                )
                .unwrap();
            }
            w.finish().unwrap();
            drop(w);
            let (m, damage, closed) = read_all(out.get_ref());
            assert_eq!(
                (m.len(), damage, closed),
                (100, None, true),
                "{compression:?}"
            );
            assert_eq!(m[99].data, b"{\"i\":99}");
        }
    }
}
