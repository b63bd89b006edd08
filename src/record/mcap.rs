//! The part of MCAP (https://mcap.dev/spec) a recording needs: an
//! unchunked file of Header, Metadata, Schema, Channel and Message records,
//! closed by DataEnd, Footer and the magic. Unchunked files need no index:
//! Foxglove and the `mcap` tools read them from the start, and a file cut
//! anywhere is valid up to its last whole record, which is what a recorder
//! that may be killed needs.
//!
//! The reader reads what it can and says where and why it stopped.

use std::fmt;

pub const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

pub const OP_HEADER: u8 = 0x01;
pub const OP_FOOTER: u8 = 0x02;
pub const OP_SCHEMA: u8 = 0x03;
pub const OP_CHANNEL: u8 = 0x04;
pub const OP_MESSAGE: u8 = 0x05;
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
        OP_DATA_END => Record::DataEnd,
        OP_FOOTER => Record::Footer,
        // Opcode 0 is reserved: a run of zero bytes is damage, not records.
        0 => return None,
        other => Record::Other(other),
    })
}

/// Reads the records of a whole or cut file.
pub fn read(bytes: &[u8]) -> Read {
    let mut out = Read {
        records: Vec::new(),
        closed: false,
        damage: None,
    };
    if bytes.len() < MAGIC.len() || &bytes[..MAGIC.len()] != MAGIC {
        out.damage = Some(if bytes.is_empty() || MAGIC.starts_with(bytes) {
            Damage::Truncated { at_byte: 0 }
        } else {
            Damage::NotMcap
        });
        return out;
    }
    let mut c = Cursor {
        b: bytes,
        at: MAGIC.len(),
    };
    loop {
        let start = c.at as u64;
        if c.at == bytes.len() {
            // A file cut exactly between records.
            out.damage = Some(Damage::Truncated { at_byte: start });
            return out;
        }
        if out.records.last() == Some(&Record::Footer) {
            if &bytes[c.at..] == MAGIC {
                out.closed = true;
            } else {
                out.damage = Some(Damage::Corrupt {
                    at_byte: start,
                    why: "bytes after the footer are not the closing magic".into(),
                });
            }
            return out;
        }
        let (Some(op), Some(len)) = (c.take(1).map(|b| b[0]), c.u64()) else {
            out.damage = Some(Damage::Truncated { at_byte: start });
            return out;
        };
        if len > MAX_RECORD {
            out.damage = Some(Damage::Corrupt {
                at_byte: start,
                why: format!("record 0x{op:02x} claims {len} bytes"),
            });
            return out;
        }
        let Some(body) = c.take(len as usize) else {
            out.damage = Some(Damage::Truncated { at_byte: start });
            return out;
        };
        match parse_body(op, body) {
            Some(r) => out.records.push(r),
            None => {
                out.damage = Some(Damage::Corrupt {
                    at_byte: start,
                    why: format!("record 0x{op:02x} of {len} bytes does not parse"),
                });
                return out;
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
