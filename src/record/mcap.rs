//! The part of MCAP (https://mcap.dev/spec) a recording needs: Header,
//! Metadata, Schema and Channel records, then Message records in LZ4
//! compressed Chunks (one every quarter second, when the recorder flushes),
//! closed by DataEnd, Footer and the magic. There is no index (no summary,
//! no message indexes): Foxglove and the `mcap` tools read such files from
//! the start, and a file cut anywhere is valid up to its last whole chunk,
//! which is what a recorder that may be killed needs.
//!
//! The reader reads what it can and says where and why it stopped.

use std::fmt;

pub const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

pub const OP_HEADER: u8 = 0x01;
pub const OP_FOOTER: u8 = 0x02;
pub const OP_SCHEMA: u8 = 0x03;
pub const OP_CHANNEL: u8 = 0x04;
pub const OP_MESSAGE: u8 = 0x05;
pub const OP_CHUNK: u8 = 0x06;
pub const OP_METADATA: u8 = 0x0C;
pub const OP_DATA_END: u8 = 0x0F;

/// A record larger than this is taken for damage, not data.
const MAX_RECORD: u64 = 64 << 20;

fn put_str(out: &mut Vec<u8>, s: &str) {
    out.extend_from_slice(&(s.len() as u32).to_le_bytes());
    out.extend_from_slice(s.as_bytes());
}

fn put_bytes(out: &mut Vec<u8>, b: &[u8]) {
    out.extend_from_slice(&(b.len() as u32).to_le_bytes());
    out.extend_from_slice(b);
}

fn put_map(out: &mut Vec<u8>, pairs: &[(String, String)]) {
    let mut body = Vec::new();
    for (k, v) in pairs {
        put_str(&mut body, k);
        put_str(&mut body, v);
    }
    put_bytes(out, &body);
}

fn record(op: u8, body: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(9 + body.len());
    out.push(op);
    out.extend_from_slice(&(body.len() as u64).to_le_bytes());
    out.extend_from_slice(body);
    out
}

pub fn header(profile: &str, library: &str) -> Vec<u8> {
    let mut b = Vec::new();
    put_str(&mut b, profile);
    put_str(&mut b, library);
    record(OP_HEADER, &b)
}

pub fn metadata(name: &str, pairs: &[(String, String)]) -> Vec<u8> {
    let mut b = Vec::new();
    put_str(&mut b, name);
    put_map(&mut b, pairs);
    record(OP_METADATA, &b)
}

pub fn schema(id: u16, name: &str, encoding: &str, data: &[u8]) -> Vec<u8> {
    let mut b = Vec::new();
    b.extend_from_slice(&id.to_le_bytes());
    put_str(&mut b, name);
    put_str(&mut b, encoding);
    put_bytes(&mut b, data);
    record(OP_SCHEMA, &b)
}

pub fn channel(id: u16, schema_id: u16, topic: &str, encoding: &str) -> Vec<u8> {
    let mut b = Vec::new();
    b.extend_from_slice(&id.to_le_bytes());
    b.extend_from_slice(&schema_id.to_le_bytes());
    put_str(&mut b, topic);
    put_str(&mut b, encoding);
    put_map(&mut b, &[]);
    record(OP_CHANNEL, &b)
}

pub fn message(channel: u16, sequence: u32, log_time_ns: u64, data: &[u8]) -> Vec<u8> {
    let mut b = Vec::with_capacity(22 + data.len());
    b.extend_from_slice(&channel.to_le_bytes());
    b.extend_from_slice(&sequence.to_le_bytes());
    b.extend_from_slice(&log_time_ns.to_le_bytes());
    b.extend_from_slice(&log_time_ns.to_le_bytes());
    b.extend_from_slice(data);
    record(OP_MESSAGE, &b)
}

/// A Chunk of whole records (messages), LZ4-compressed, with the log time
/// span of its messages.
pub fn chunk(records: &[u8], start_ns: u64, end_ns: u64) -> Vec<u8> {
    use std::io::Write;
    // The frame's content checksum makes a damaged chunk fail to open,
    // rather than open to wrong bytes.
    let info = lz4_flex::frame::FrameInfo::new().content_checksum(true);
    let mut enc = lz4_flex::frame::FrameEncoder::with_frame_info(info, Vec::new());
    // Writing into a Vec cannot fail.
    let compressed = enc
        .write_all(records)
        .map_err(lz4_flex::frame::Error::from)
        .and_then(|_| enc.finish())
        .unwrap_or_default();
    let mut b = Vec::with_capacity(40 + compressed.len());
    b.extend_from_slice(&start_ns.to_le_bytes());
    b.extend_from_slice(&end_ns.to_le_bytes());
    b.extend_from_slice(&(records.len() as u64).to_le_bytes());
    b.extend_from_slice(&0u32.to_le_bytes());
    put_str(&mut b, "lz4");
    b.extend_from_slice(&(compressed.len() as u64).to_le_bytes());
    b.extend_from_slice(&compressed);
    record(OP_CHUNK, &b)
}

/// DataEnd, an empty summary's Footer and the closing magic. CRCs are 0:
/// "not computed", which the format allows.
pub fn trailer() -> Vec<u8> {
    let mut out = record(OP_DATA_END, &0u32.to_le_bytes());
    let mut f = Vec::new();
    f.extend_from_slice(&0u64.to_le_bytes());
    f.extend_from_slice(&0u64.to_le_bytes());
    f.extend_from_slice(&0u32.to_le_bytes());
    out.extend(record(OP_FOOTER, &f));
    out.extend_from_slice(MAGIC);
    out
}

/// One record as read back.
#[derive(Clone, Debug, PartialEq)]
pub enum Record {
    Header {
        profile: String,
    },
    Metadata {
        name: String,
        pairs: Vec<(String, String)>,
    },
    Schema {
        id: u16,
        name: String,
    },
    Channel {
        id: u16,
        schema_id: u16,
        topic: String,
    },
    Message {
        channel: u16,
        log_time_ns: u64,
        data: Vec<u8>,
    },
    /// The compressed records of a chunk, still to be opened.
    Chunk {
        compression: String,
        uncompressed_size: u64,
        records: Vec<u8>,
    },
    DataEnd,
    Footer,
    /// An opcode this reader does not use (the format allows them).
    Other(u8),
}

/// Why reading stopped before the end of a whole file.
#[derive(Clone, Debug, PartialEq)]
pub enum Damage {
    NotMcap,
    /// The file ends inside a record: a recorder that was killed.
    Truncated {
        at_byte: u64,
    },
    /// A record does not make sense.
    Corrupt {
        at_byte: u64,
        why: String,
    },
}

impl fmt::Display for Damage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Damage::NotMcap => {
                f.write_str("not an MCAP file (its first 8 bytes are not the MCAP magic)")
            }
            Damage::Truncated { at_byte } => {
                write!(
                    f,
                    "truncated at byte {at_byte}, inside a record (the recorder was stopped while writing?)"
                )
            }
            Damage::Corrupt { at_byte, why } => write!(f, "damaged at byte {at_byte}: {why}"),
        }
    }
}

/// Everything read, and the damage that stopped the reading, if any.
#[derive(Debug)]
pub struct Read {
    pub records: Vec<Record>,
    /// The closing Footer and magic were read.
    pub closed: bool,
    pub damage: Option<Damage>,
}

struct Cursor<'a> {
    b: &'a [u8],
    at: usize,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        let end = self.at.checked_add(n)?;
        let s = self.b.get(self.at..end)?;
        self.at = end;
        Some(s)
    }
    fn u16(&mut self) -> Option<u16> {
        Some(u16::from_le_bytes(self.take(2)?.try_into().ok()?))
    }
    fn u32(&mut self) -> Option<u32> {
        Some(u32::from_le_bytes(self.take(4)?.try_into().ok()?))
    }
    fn u64(&mut self) -> Option<u64> {
        Some(u64::from_le_bytes(self.take(8)?.try_into().ok()?))
    }
    fn string(&mut self) -> Option<String> {
        let n = self.u32()? as usize;
        String::from_utf8(self.take(n)?.to_vec()).ok()
    }
    fn map(&mut self) -> Option<Vec<(String, String)>> {
        let n = self.u32()? as usize;
        let mut inner = Cursor {
            b: self.take(n)?,
            at: 0,
        };
        let mut out = Vec::new();
        while inner.at < inner.b.len() {
            out.push((inner.string()?, inner.string()?));
        }
        Some(out)
    }
}

fn parse_body(op: u8, body: &[u8]) -> Option<Record> {
    let mut c = Cursor { b: body, at: 0 };
    Some(match op {
        OP_HEADER => Record::Header {
            profile: c.string()?,
        },
        OP_METADATA => Record::Metadata {
            name: c.string()?,
            pairs: c.map()?,
        },
        OP_SCHEMA => Record::Schema {
            id: c.u16()?,
            name: c.string()?,
        },
        OP_CHANNEL => Record::Channel {
            id: c.u16()?,
            schema_id: c.u16()?,
            topic: c.string()?,
        },
        OP_MESSAGE => {
            let channel = c.u16()?;
            let _sequence = c.u32()?;
            let log_time_ns = c.u64()?;
            let _publish = c.u64()?;
            Record::Message {
                channel,
                log_time_ns,
                data: body[c.at..].to_vec(),
            }
        }
        OP_CHUNK => {
            let _start = c.u64()?;
            let _end = c.u64()?;
            let uncompressed_size = c.u64()?;
            let _crc = c.u32()?;
            let compression = c.string()?;
            let n = c.u64()? as usize;
            Record::Chunk {
                compression,
                uncompressed_size,
                records: c.take(n)?.to_vec(),
            }
        }
        OP_DATA_END => Record::DataEnd,
        OP_FOOTER => Record::Footer,
        // Opcode 0 is reserved: a run of zero bytes is damage, not records.
        0 => return None,
        other => Record::Other(other),
    })
}

fn open_chunk(compression: &str, size: u64, records: &[u8]) -> Result<Vec<u8>, String> {
    use std::io::Read as _;
    if size > MAX_RECORD {
        return Err(format!("a chunk claims {size} bytes uncompressed"));
    }
    let inner = match compression {
        "" => records.to_vec(),
        "lz4" => {
            let mut out = Vec::with_capacity(size as usize);
            lz4_flex::frame::FrameDecoder::new(records)
                .take(MAX_RECORD)
                .read_to_end(&mut out)
                .map_err(|e| format!("a chunk does not decompress: {e}"))?;
            out
        }
        other => {
            return Err(format!(
                "a chunk is compressed with {other:?}, which this reader does not read"
            ));
        }
    };
    if inner.len() as u64 != size {
        return Err(format!(
            "a chunk holds {} bytes, its header says {size}",
            inner.len()
        ));
    }
    Ok(inner)
}

/// Reads the records of a whole or cut file.
pub fn read(bytes: &[u8]) -> Read {
    let mut records = Vec::new();
    let (closed, damage) = visit(bytes, &mut |r| {
        records.push(r);
        true
    });
    Read {
        records,
        closed,
        damage,
    }
}

/// Hands each record of a whole or cut file to `f`, chunks opened, in
/// order, until `f` returns false or the file ends; returns whether the
/// file was closed, and the damage that stopped the reading. Nothing is
/// kept: a long recording reads in the memory of what `f` keeps.
pub fn visit(bytes: &[u8], f: &mut dyn FnMut(Record) -> bool) -> (bool, Option<Damage>) {
    if bytes.len() < MAGIC.len() || &bytes[..MAGIC.len()] != MAGIC {
        let d = if bytes.is_empty() || MAGIC.starts_with(bytes) {
            Damage::Truncated { at_byte: 0 }
        } else {
            Damage::NotMcap
        };
        return (false, Some(d));
    }
    let mut c = Cursor {
        b: bytes,
        at: MAGIC.len(),
    };
    let mut after_footer = false;
    loop {
        let start = c.at as u64;
        if c.at == bytes.len() {
            // A file cut exactly between records.
            return (false, Some(Damage::Truncated { at_byte: start }));
        }
        if after_footer {
            if &bytes[c.at..] == MAGIC {
                return (true, None);
            }
            return (
                false,
                Some(Damage::Corrupt {
                    at_byte: start,
                    why: "bytes after the footer are not the closing magic".into(),
                }),
            );
        }
        let (Some(op), Some(len)) = (c.take(1).map(|b| b[0]), c.u64()) else {
            return (false, Some(Damage::Truncated { at_byte: start }));
        };
        if len > MAX_RECORD {
            return (
                false,
                Some(Damage::Corrupt {
                    at_byte: start,
                    why: format!("record 0x{op:02x} claims {len} bytes"),
                }),
            );
        }
        let Some(body) = c.take(len as usize) else {
            return (false, Some(Damage::Truncated { at_byte: start }));
        };
        match parse_body(op, body) {
            Some(Record::Chunk {
                compression,
                uncompressed_size,
                records,
            }) => {
                let inner = match open_chunk(&compression, uncompressed_size, &records) {
                    Ok(inner) => inner,
                    Err(why) => {
                        return (
                            false,
                            Some(Damage::Corrupt {
                                at_byte: start,
                                why,
                            }),
                        );
                    }
                };
                // The chunk's records, read as a file's are.
                let mut file = MAGIC.to_vec();
                file.extend_from_slice(&inner);
                drop(inner);
                let mut stopped = false;
                let (_, damage) = visit(&file, &mut |r| {
                    let go_on = f(r);
                    stopped |= !go_on;
                    go_on
                });
                if stopped {
                    return (false, None);
                }
                match damage {
                    Some(Damage::Truncated { at_byte }) if at_byte as usize == file.len() => {}
                    Some(d) => {
                        return (
                            false,
                            Some(Damage::Corrupt {
                                at_byte: start,
                                why: format!("inside the chunk: {d}"),
                            }),
                        );
                    }
                    None => {}
                }
            }
            Some(r) => {
                after_footer = r == Record::Footer;
                if !f(r) {
                    return (false, None);
                }
            }
            None => {
                return (
                    false,
                    Some(Damage::Corrupt {
                        at_byte: start,
                        why: format!("record 0x{op:02x} of {len} bytes does not parse"),
                    }),
                );
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file() -> Vec<u8> {
        let mut f = MAGIC.to_vec();
        f.extend(header("roboevi", "test"));
        f.extend(schema(1, "s", "jsonschema", b"{}"));
        f.extend(channel(1, 1, "/t", "json"));
        f.extend(message(1, 0, 5, b"{\"a\":1}"));
        f.extend(message(1, 1, 6, b"{\"a\":2}"));
        f
    }

    #[test]
    fn a_closed_file_reads_whole() {
        let mut f = file();
        f.extend(trailer());
        let r = read(&f);
        assert!(r.closed, "{:?}", r.damage);
        assert_eq!(r.damage, None);
        let messages = r
            .records
            .iter()
            .filter(|r| matches!(r, Record::Message { .. }))
            .count();
        assert_eq!(messages, 2);
        assert_eq!(
            r.records[3],
            Record::Message {
                channel: 1,
                log_time_ns: 5,
                data: b"{\"a\":1}".to_vec()
            }
        );
    }

    #[test]
    fn every_cut_reads_the_whole_records_before_it() {
        let f = file();
        let whole: Vec<usize> = {
            // Offsets at which each record ends.
            let mut ends = vec![];
            let mut at = 8;
            while at < f.len() {
                let len = u64::from_le_bytes(f[at + 1..at + 9].try_into().unwrap()) as usize;
                at += 9 + len;
                ends.push(at);
            }
            ends
        };
        for cut in 0..f.len() {
            let r = read(&f[..cut]);
            let expected = whole.iter().filter(|&&e| e <= cut).count();
            assert_eq!(r.records.len(), expected, "cut at {cut}");
            assert!(
                matches!(r.damage, Some(Damage::Truncated { .. })),
                "cut at {cut}"
            );
        }
    }

    #[test]
    fn chunks_open_to_their_messages_and_a_bad_one_is_damage() {
        let mut inner = Vec::new();
        for i in 0..50u64 {
            inner.extend(message(1, i as u32, i, format!("{{\"i\":{i}}}").as_bytes()));
        }
        let mut f = file();
        f.extend(chunk(&inner, 0, 49));
        f.extend(trailer());
        let r = read(&f);
        assert!(r.closed, "{:?}", r.damage);
        let messages: Vec<_> = r
            .records
            .iter()
            .filter_map(|r| match r {
                Record::Message { log_time_ns, .. } => Some(*log_time_ns),
                _ => None,
            })
            .collect();
        assert_eq!(messages.len(), 52);
        assert_eq!(messages[2..], (0..50).collect::<Vec<_>>()[..]);
        // Flip a byte inside the compressed data.
        let at = f.len() - trailer().len() - 20;
        f[at] ^= 0x5a;
        let r = read(&f);
        assert!(
            matches!(r.damage, Some(Damage::Corrupt { .. })),
            "{:?}",
            r.damage
        );
        assert_eq!(r.records.len(), 5, "the records before the chunk");
    }

    #[test]
    fn garbage_is_damage_with_its_offset() {
        let mut f = file();
        let at = f.len() as u64;
        f.extend([0u8; 40]);
        let r = read(&f);
        assert_eq!(r.records.len(), 5);
        match r.damage {
            Some(Damage::Corrupt { at_byte, .. }) => assert_eq!(at_byte, at),
            other => panic!("{other:?}"),
        }
        assert_eq!(read(b"PK\x03\x04 not mcap").damage, Some(Damage::NotMcap));
    }
}
