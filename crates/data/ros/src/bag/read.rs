//! One MCAP file read with every length checked before anything is allocated.
//!
//! A bag's files come from recorders that get killed and disks that fail, so nothing in them is
//! trusted: a record's length must fit in the bytes left in the file, a string or a byte array
//! in the bytes left in its record, a chunk's uncompressed size within what its compression
//! can produce. The records the import needs (schema, channel, message, chunk, and in the
//! summary statistics) are parsed here; chunks are decompressed and their CRCs checked by the
//! `mcap` crate's sans-io [`LinearReader`], handed one whole, checked chunk at a time with a
//! record length limit of that chunk's size. (`mcap`'s own record parsers reserve a string's
//! declared length before reading it, up to 4 GiB from four bytes, and its streaming reader
//! adds a record's declared length to its buffer size unchecked.)
//!
//! A file is *finished* when it ends with a footer record and the closing magic. A finished
//! file that does not read to its data end record is corrupt. An unfinished one is a recording
//! cut short: its whole records are read, and where the cut is comes back as a [`CutShort`].

use std::collections::{HashMap, VecDeque};
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use super::{BagError, BagMessage, CutAt, CutShort, TopicInfo};

/// The 8 bytes an MCAP file starts and ends with.
pub const MAGIC: [u8; 8] = [0x89, b'M', b'C', b'A', b'P', b'0', b'\r', b'\n'];

/// Opcode (1 byte) and length (8 bytes) before every record's body.
const FRAME: u64 = 9;

/// A footer record (frame + summary start, summary offset start, CRC) and the closing magic.
const FOOTER_AND_MAGIC: u64 = FRAME + 20 + 8;

/// The largest record body parsed (schema, channel, message, chunk) and the largest
/// decompressed chunk: twice the largest message the import reads (a 16384x16384 `rgba8`
/// image is 1 GiB).
pub const MAX_RECORD_BYTES: u64 = 2 << 30;

/// No zstd or lz4 data decompresses to more than this many times its size (zstd's densest
/// form, a run-length block, is 4 bytes for 128 KiB; lz4 stays under 256x).
const MAX_COMPRESSION_RATIO: u64 = 1 << 15;

mod op {
    pub const FOOTER: u8 = 0x02;
    pub const SCHEMA: u8 = 0x03;
    pub const CHANNEL: u8 = 0x04;
    pub const MESSAGE: u8 = 0x05;
    pub const CHUNK: u8 = 0x06;
    pub const CHUNK_INDEX: u8 = 0x08;
    pub const ATTACHMENT_INDEX: u8 = 0x0a;
    pub const STATISTICS: u8 = 0x0b;
    pub const METADATA_INDEX: u8 = 0x0d;
    pub const SUMMARY_OFFSET: u8 = 0x0e;
    pub const DATA_END: u8 = 0x0f;
}

/// The record an opcode introduces, for messages.
pub fn record_name(opcode: u8) -> &'static str {
    match opcode {
        0x01 => "header",
        op::FOOTER => "footer",
        op::SCHEMA => "schema",
        op::CHANNEL => "channel",
        op::MESSAGE => "message",
        op::CHUNK => "chunk",
        0x07 => "message index",
        op::CHUNK_INDEX => "chunk index",
        0x09 => "attachment",
        op::ATTACHMENT_INDEX => "attachment index",
        op::STATISTICS => "statistics",
        0x0c => "metadata",
        op::METADATA_INDEX => "metadata index",
        op::SUMMARY_OFFSET => "summary offset",
        op::DATA_END => "data end",
        0x80..=0xff => "user-defined",
        _ => "unknown",
    }
}

/// What is wrong with a file's bytes ([`BagError::Corrupt`] adds the file and the byte).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Corruption {
    /// A record longer than the rest of the file (or the rest of its chunk or summary).
    #[error("a {record} record of {len} bytes, but {left} bytes are left")]
    PastEnd {
        /// The record.
        record: &'static str,
        /// Its declared body length.
        len: u64,
        /// Bytes left after its opcode and length.
        left: u64,
    },
    /// The file ends inside a record's opcode and length, or between records, before its data
    /// end record.
    #[error("the file ends before its data end record, though it has a footer")]
    EndsEarly,
    /// A record body too short for one of its fields, or a field that is not what it must be.
    #[error("{record} record: {field} {problem}")]
    Field {
        /// The record.
        record: &'static str,
        /// The field.
        field: &'static str,
        /// What is wrong (`runs past the record`, `is not UTF-8`, ...).
        problem: &'static str,
    },
    /// A record larger than [`MAX_RECORD_BYTES`].
    #[error("a {record} record of {len} bytes (more than the {MAX_RECORD_BYTES} a bag record may have)")]
    TooLarge {
        /// The record.
        record: &'static str,
        /// Its length.
        len: u64,
    },
    /// A record with opcode 0, which MCAP reserves.
    #[error("opcode 0x00 is not an MCAP record")]
    ZeroOpcode,
    /// A chunk's uncompressed size that its compressed bytes cannot give.
    #[error("a {compression} chunk of {compressed} bytes claims {uncompressed} uncompressed bytes")]
    ChunkSize {
        /// `zstd`, `lz4` or `uncompressed`.
        compression: String,
        /// Its compressed size.
        compressed: u64,
        /// Its claimed uncompressed size.
        uncompressed: u64,
    },
    /// The chunk did not decompress or failed its CRC.
    #[error("chunk: {0}")]
    Chunk(#[source] mcap::McapError),
    /// A schema id 0, or an id defined twice with different contents.
    #[error("{what} {id} {problem}")]
    Definition {
        /// `schema` or `channel`.
        what: &'static str,
        /// The id.
        id: u16,
        /// `is 0, which MCAP reserves`, `is defined twice, differently`.
        problem: &'static str,
    },
    /// A channel whose schema is not defined before it.
    #[error("channel {channel} names schema {schema}, which no schema record before it defines")]
    UnknownSchema {
        /// The channel.
        channel: u16,
        /// Its schema id.
        schema: u16,
    },
    /// A message whose channel is not defined before it.
    #[error("message on channel {channel}, which no channel record before it defines")]
    UnknownChannel {
        /// The channel id.
        channel: u16,
    },
    /// The footer's summary start is outside the file.
    #[error("the footer puts the summary at byte {start}, outside 8..={footer}")]
    SummaryStart {
        /// The footer's summary start.
        start: u64,
        /// Where the footer is.
        footer: u64,
    },
    /// A record in the summary section that does not belong there.
    #[error("a {record} record in the summary section")]
    NotSummary {
        /// The record.
        record: &'static str,
    },
    /// The summary section's CRC does not match.
    #[error("summary CRC {saved:08x}, but its bytes give {calculated:08x}")]
    SummaryCrc {
        /// The footer's CRC.
        saved: u32,
        /// Of the bytes read.
        calculated: u32,
    },
}

/// CRC-32 (IEEE 802.3, reflected, as zlib and MCAP compute it), table-driven.
#[derive(Debug, Clone, Copy)]
struct Crc32(u32);

const CRC_TABLE: [u32; 256] = {
    let mut table = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 == 1 { 0xedb8_8320 ^ (c >> 1) } else { c >> 1 };
            k += 1;
        }
        table[i] = c;
        i += 1;
    }
    table
};

impl Crc32 {
    fn new() -> Self {
        Self(!0)
    }

    fn update(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = CRC_TABLE[((self.0 ^ u32::from(b)) & 0xff) as usize] ^ (self.0 >> 8);
        }
    }

    fn finish(self) -> u32 {
        !self.0
    }
}

/// A record body's fields, read front to back, each checked against the bytes left.
struct Fields<'a> {
    record: &'static str,
    rest: &'a [u8],
}

impl<'a> Fields<'a> {
    fn new(record: &'static str, body: &'a [u8]) -> Self {
        Self { record, rest: body }
    }

    fn err(&self, field: &'static str, problem: &'static str) -> Corruption {
        Corruption::Field { record: self.record, field, problem }
    }

    fn take(&mut self, n: u64, field: &'static str) -> Result<&'a [u8], Corruption> {
        let n = usize::try_from(n).ok().filter(|&n| n <= self.rest.len());
        let n = n.ok_or_else(|| self.err(field, "runs past the record"))?;
        let (head, tail) = self.rest.split_at(n);
        self.rest = tail;
        Ok(head)
    }

    fn array<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], Corruption> {
        let b = self.take(N as u64, field)?;
        Ok(b.try_into().expect("took N bytes"))
    }

    fn u16(&mut self, field: &'static str) -> Result<u16, Corruption> {
        self.array(field).map(u16::from_le_bytes)
    }

    fn u32(&mut self, field: &'static str) -> Result<u32, Corruption> {
        self.array(field).map(u32::from_le_bytes)
    }

    fn u64(&mut self, field: &'static str) -> Result<u64, Corruption> {
        self.array(field).map(u64::from_le_bytes)
    }

    /// A `u32`-prefixed byte array.
    fn bytes(&mut self, field: &'static str) -> Result<&'a [u8], Corruption> {
        let n = self.u32(field)?;
        self.take(u64::from(n), field)
    }

    /// A `u32`-prefixed UTF-8 string.
    fn string(&mut self, field: &'static str) -> Result<&'a str, Corruption> {
        let b = self.bytes(field)?;
        std::str::from_utf8(b).map_err(|_| self.err(field, "is not UTF-8"))
    }

    /// Whatever is left.
    fn rest(self) -> &'a [u8] {
        self.rest
    }
}

/// A schema's name (the ROS type).
fn parse_schema(body: &[u8]) -> Result<(u16, Arc<str>), Corruption> {
    let mut f = Fields::new("schema", body);
    let id = f.u16("id")?;
    let name = f.string("name")?;
    f.string("encoding")?;
    f.bytes("data")?;
    if id == 0 {
        return Err(Corruption::Definition { what: "schema", id, problem: "is 0, which MCAP reserves" });
    }
    Ok((id, Arc::from(name)))
}

/// A channel: id, schema id, topic, message encoding.
struct Channel {
    id: u16,
    schema: u16,
    topic: Arc<str>,
    encoding: Arc<str>,
}

fn parse_channel(body: &[u8]) -> Result<Channel, Corruption> {
    let mut f = Fields::new("channel", body);
    let id = f.u16("id")?;
    let schema = f.u16("schema id")?;
    let topic = Arc::from(f.string("topic")?);
    let encoding = Arc::from(f.string("message encoding")?);
    // The metadata map: a byte length, then key and value strings, not read.
    f.bytes("metadata")?;
    Ok(Channel { id, schema, topic, encoding })
}

/// A chunk's header and its records section.
struct ChunkHeader<'a> {
    uncompressed_size: u64,
    compression: &'a str,
    records: &'a [u8],
}

fn parse_chunk(body: &[u8]) -> Result<ChunkHeader<'_>, Corruption> {
    let mut f = Fields::new("chunk", body);
    f.u64("message start time")?;
    f.u64("message end time")?;
    let uncompressed_size = f.u64("uncompressed size")?;
    f.u32("uncompressed CRC")?;
    let compression = f.string("compression")?;
    let compressed_size = f.u64("records size")?;
    let records = f.take(compressed_size, "records")?;
    Ok(ChunkHeader { uncompressed_size, compression, records })
}

/// A file's footer: where its summary starts (0: no summary) and the summary's CRC.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Footer {
    /// Offset of the summary section, 0 when there is none.
    pub summary_start: u64,
    /// The CRC of the summary and the footer's first fields (0: not computed).
    pub summary_crc: u32,
    /// Offset of the footer record.
    pub at: u64,
}

/// Checks the opening magic and reads the footer, if the file ends with one.
pub fn footer<R: Read + Seek>(file: &mut R, path: &Path, len: u64) -> Result<Option<Footer>, BagError> {
    let io = |source| BagError::Io { path: path.to_path_buf(), source };
    let mut magic = [0u8; 8];
    if len < 8 || file.read_exact(&mut magic).is_err() || magic != MAGIC {
        return Err(BagError::NotMcap { path: path.to_path_buf() });
    }
    if len < 8 + FOOTER_AND_MAGIC {
        return Ok(None);
    }
    let at = len - FOOTER_AND_MAGIC;
    file.seek(SeekFrom::Start(at)).map_err(io)?;
    let mut tail = [0u8; FOOTER_AND_MAGIC as usize];
    file.read_exact(&mut tail).map_err(io)?;
    let is_footer = tail[0] == op::FOOTER && tail[1..9] == 20u64.to_le_bytes() && tail[29..] == MAGIC;
    if !is_footer {
        return Ok(None);
    }
    let mut f = Fields::new("footer", &tail[9..29]);
    let summary_start = f.u64("summary start").expect("20 bytes");
    f.u64("summary offset start").expect("20 bytes");
    let summary_crc = f.u32("summary CRC").expect("20 bytes");
    Ok(Some(Footer { summary_start, summary_crc, at }))
}

/// Reads a file's topics from its summary section (`None`: the file has no footer or no
/// summary). Topics carry their message counts when the summary has statistics.
pub fn summary_topics(path: &Path) -> Result<Option<Vec<TopicInfo>>, BagError> {
    let io = |source| BagError::Io { path: path.to_path_buf(), source };
    let mut file = std::fs::File::open(path).map_err(io)?;
    let len = file.metadata().map_err(io)?.len();
    let Some(footer) = footer(&mut file, path, len)? else { return Ok(None) };
    if footer.summary_start == 0 {
        return Ok(None);
    }
    let corrupt = |at, what| BagError::Corrupt { path: path.to_path_buf(), at, what };
    if footer.summary_start < 8 || footer.summary_start > footer.at {
        return Err(corrupt(footer.at, Corruption::SummaryStart { start: footer.summary_start, footer: footer.at }));
    }
    file.seek(SeekFrom::Start(footer.summary_start)).map_err(io)?;
    let mut r = std::io::BufReader::new(file);
    let mut crc = Crc32::new();
    let mut schemas: HashMap<u16, Arc<str>> = HashMap::new();
    let mut channels: Vec<Channel> = Vec::new();
    let mut counts: Option<HashMap<u16, u64>> = None;
    let mut pos = footer.summary_start;
    while pos < footer.at {
        let at = pos;
        let mut frame = [0u8; FRAME as usize];
        if footer.at - pos < FRAME {
            return Err(corrupt(at, Corruption::PastEnd { record: "summary", len: FRAME, left: footer.at - pos }));
        }
        r.read_exact(&mut frame).map_err(io)?;
        crc.update(&frame);
        let (opcode, len) = (frame[0], u64::from_le_bytes(frame[1..].try_into().expect("8 bytes")));
        pos += FRAME;
        let record = record_name(opcode);
        if !matches!(
            opcode,
            op::SCHEMA
                | op::CHANNEL
                | op::STATISTICS
                | op::CHUNK_INDEX
                | op::ATTACHMENT_INDEX
                | op::METADATA_INDEX
                | op::SUMMARY_OFFSET
        ) {
            return Err(corrupt(at, Corruption::NotSummary { record }));
        }
        if len > footer.at - pos {
            return Err(corrupt(at, Corruption::PastEnd { record, len, left: footer.at - pos }));
        }
        if len > MAX_RECORD_BYTES {
            return Err(corrupt(at, Corruption::TooLarge { record, len }));
        }
        let mut body = Vec::new();
        (&mut r).take(len).read_to_end(&mut body).map_err(io)?;
        crc.update(&body);
        pos += len;
        match opcode {
            op::SCHEMA => {
                let (id, name) = parse_schema(&body).map_err(|w| corrupt(at, w))?;
                schemas.insert(id, name);
            }
            op::CHANNEL => channels.push(parse_channel(&body).map_err(|w| corrupt(at, w))?),
            op::STATISTICS => counts = Some(parse_statistics(&body).map_err(|w| corrupt(at, w))?),
            _ => {}
        }
    }
    if footer.summary_crc != 0 {
        // Through the footer's summary offset start, as the MCAP spec defines the CRC.
        let mut head = [0u8; (FRAME + 16) as usize];
        r.read_exact(&mut head).map_err(io)?;
        crc.update(&head);
        let calculated = crc.finish();
        if calculated != footer.summary_crc {
            return Err(corrupt(footer.at, Corruption::SummaryCrc { saved: footer.summary_crc, calculated }));
        }
    }
    let topics = channels
        .into_iter()
        .map(|c| TopicInfo {
            topic: c.topic.to_string(),
            ros_type: schemas.get(&c.schema).map(|s| s.to_string()).unwrap_or_default(),
            message_encoding: c.encoding.to_string(),
            messages: counts.as_ref().map(|m| m.get(&c.id).copied().unwrap_or(0)),
        })
        .collect();
    Ok(Some(topics))
}

/// A statistics record's per-channel message counts.
fn parse_statistics(body: &[u8]) -> Result<HashMap<u16, u64>, Corruption> {
    let mut f = Fields::new("statistics", body);
    f.u64("message count")?;
    f.u16("schema count")?;
    for field in ["channel count", "attachment count", "metadata count", "chunk count"] {
        f.u32(field)?;
    }
    f.u64("message start time")?;
    f.u64("message end time")?;
    let mut map = Fields::new("statistics", f.bytes("channel message counts")?);
    let mut counts = HashMap::new();
    while !map.rest.is_empty() {
        let id = map.u16("channel message counts")?;
        counts.insert(id, map.u64("channel message counts")?);
    }
    Ok(counts)
}

/// A channel linked to its schema: topic, ROS type (the schema's name), message encoding.
type Linked = (Arc<str>, Arc<str>, Arc<str>);

/// The messages of one MCAP file, in file order, with every length checked.
pub struct FileMessages<R> {
    r: R,
    path: PathBuf,
    len: u64,
    /// Bytes consumed so far.
    pos: u64,
    /// Whether the file ends with a footer (then a cut is corruption).
    finished: bool,
    schemas: HashMap<u16, Arc<str>>,
    channels: HashMap<u16, Linked>,
    /// Messages of the chunk read last, not yet given out.
    pending: VecDeque<BagMessage>,
    /// Reading has ended (data end, a cut, an error).
    done: bool,
    cut: Option<CutShort>,
}

impl<R> std::fmt::Debug for FileMessages<R> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FileMessages").field("path", &self.path).field("pos", &self.pos).finish()
    }
}

/// Fills `buf` as far as the reader goes; returns how many bytes it got.
fn read_up_to<R: Read>(r: &mut R, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match r.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(got)
}

impl<R: Read + Seek> FileMessages<R> {
    /// Starts reading `r` (`len` bytes, at its start), checking its magic and looking for its
    /// footer.
    pub fn new(mut r: R, path: &Path, len: u64) -> Result<Self, BagError> {
        let finished = footer(&mut r, path, len)?.is_some();
        r.seek(SeekFrom::Start(8)).map_err(|source| BagError::Io { path: path.to_path_buf(), source })?;
        Ok(Self {
            r,
            path: path.to_path_buf(),
            len,
            pos: 8,
            finished,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            pending: VecDeque::new(),
            done: false,
            cut: None,
        })
    }

    /// Bytes read so far.
    pub fn bytes_read(&self) -> u64 {
        self.pos
    }

    /// The file's length.
    pub fn file_len(&self) -> u64 {
        self.len
    }

    /// Where the file was cut short, once reading has ended there.
    pub fn cut_short(&self) -> Option<&CutShort> {
        self.cut.as_ref()
    }

    fn corrupt(&self, at: u64, what: Corruption) -> BagError {
        BagError::Corrupt { path: self.path.clone(), at, what }
    }

    fn io(&self, source: std::io::Error) -> BagError {
        BagError::Io { path: self.path.clone(), source }
    }

    /// The file ends at `at` inside (or just before) a record: cut short if unfinished.
    fn ends_at(&mut self, at: u64, cut: CutAt, what: Corruption) -> Result<(), BagError> {
        self.done = true;
        if self.finished {
            return Err(self.corrupt(at, what));
        }
        self.cut = Some(CutShort { file: self.path.clone(), file_len: self.len, at, cut });
        Ok(())
    }

    /// Reads the next top-level record that holds messages, queueing them.
    fn advance(&mut self) -> Result<(), BagError> {
        let at = self.pos;
        let mut frame = [0u8; FRAME as usize];
        let got = read_up_to(&mut self.r, &mut frame).map_err(|e| self.io(e))?;
        self.pos += got as u64;
        if got < frame.len() {
            let cut = if got == 0 { CutAt::Between } else { CutAt::Frame };
            return self.ends_at(at, cut, Corruption::EndsEarly);
        }
        let (opcode, len) = (frame[0], u64::from_le_bytes(frame[1..].try_into().expect("8 bytes")));
        let record = record_name(opcode);
        if opcode == 0 {
            // Zeros where records should be: what some file systems leave after a crash.
            return self.ends_at(at, CutAt::NotARecord, Corruption::ZeroOpcode);
        }
        let left = self.len.saturating_sub(self.pos);
        if len > left {
            return self.ends_at(at, CutAt::Record { kind: record, len }, Corruption::PastEnd { record, len, left });
        }
        match opcode {
            op::SCHEMA | op::CHANNEL | op::MESSAGE | op::CHUNK => {}
            op::DATA_END | op::FOOTER => {
                // The summary that follows repeats what the import needs.
                self.done = true;
                if !self.finished {
                    let end = self.pos + len;
                    self.cut =
                        Some(CutShort { file: self.path.clone(), file_len: self.len, at: end, cut: CutAt::Summary });
                }
                return Ok(());
            }
            _ => {
                // Indexes, attachments, metadata: skipped unread (small ones read past, so that
                // a buffered reader keeps its buffer).
                if len <= 8192 {
                    std::io::copy(&mut (&mut self.r).take(len), &mut std::io::sink()).map_err(|e| self.io(e))?;
                } else {
                    let by = i64::try_from(len).expect("at most the file's length");
                    self.r.seek(SeekFrom::Current(by)).map_err(|e| self.io(e))?;
                }
                self.pos += len;
                return Ok(());
            }
        }
        if len > MAX_RECORD_BYTES {
            return Err(self.corrupt(at, Corruption::TooLarge { record, len }));
        }
        let mut body = Vec::new();
        let got = (&mut self.r).take(len).read_to_end(&mut body).map_err(|e| self.io(e))?;
        self.pos += got as u64;
        if (got as u64) < len {
            // The file shrank while it was read.
            let what = Corruption::PastEnd { record, len, left: got as u64 };
            return self.ends_at(at, CutAt::Record { kind: record, len }, what);
        }
        let body_at = at + FRAME;
        if opcode == op::CHUNK {
            self.chunk(at, &frame, &body)
        } else {
            self.record(opcode, &body).map_err(|w| self.corrupt(body_at, w))
        }
    }

    /// A schema, channel or message record (in the file or in a chunk).
    fn record(&mut self, opcode: u8, body: &[u8]) -> Result<(), Corruption> {
        match opcode {
            op::SCHEMA => {
                let (id, name) = parse_schema(body)?;
                match self.schemas.get(&id) {
                    Some(old) if *old != name => {
                        return Err(Corruption::Definition {
                            what: "schema",
                            id,
                            problem: "is defined twice, differently",
                        });
                    }
                    Some(_) => {}
                    None => {
                        self.schemas.insert(id, name);
                    }
                }
            }
            op::CHANNEL => {
                let c = parse_channel(body)?;
                let ros_type = match c.schema {
                    0 => Arc::from(""),
                    id => {
                        self.schemas.get(&id).cloned().ok_or(Corruption::UnknownSchema { channel: c.id, schema: id })?
                    }
                };
                let new = (c.topic, ros_type, c.encoding);
                match self.channels.get(&c.id) {
                    Some(old) if *old != new => {
                        return Err(Corruption::Definition {
                            what: "channel",
                            id: c.id,
                            problem: "is defined twice, differently",
                        });
                    }
                    Some(_) => {}
                    None => {
                        self.channels.insert(c.id, new);
                    }
                }
            }
            op::MESSAGE => {
                let mut f = Fields::new("message", body);
                let channel = f.u16("channel id")?;
                f.u32("sequence")?;
                let log_time = f.u64("log time")?;
                let publish_time = f.u64("publish time")?;
                let (topic, ros_type, message_encoding) =
                    self.channels.get(&channel).cloned().ok_or(Corruption::UnknownChannel { channel })?;
                self.pending.push_back(BagMessage {
                    topic,
                    ros_type,
                    message_encoding,
                    log_time,
                    publish_time,
                    data: f.rest().to_vec(),
                });
            }
            _ => {} // anything else inside a chunk is skipped
        }
        Ok(())
    }

    /// A chunk record at `at` (`frame` its opcode and length, `body` the rest): checked, then
    /// decompressed and CRC-checked by `mcap`, its records parsed here.
    fn chunk(&mut self, at: u64, frame: &[u8], body: &[u8]) -> Result<(), BagError> {
        let body_at = at + FRAME;
        let h = parse_chunk(body).map_err(|w| self.corrupt(body_at, w))?;
        let compressed = h.records.len() as u64;
        let uncompressed = h.uncompressed_size;
        let fits = match h.compression {
            "" => uncompressed == compressed,
            _ => {
                uncompressed <= MAX_RECORD_BYTES
                    && uncompressed <= compressed.max(1).saturating_mul(MAX_COMPRESSION_RATIO)
            }
        };
        // No record inside can be longer than the chunk's body, or its uncompressed records.
        let limit = uncompressed.max(body.len() as u64);
        if !fits {
            let compression = if h.compression.is_empty() { "uncompressed" } else { h.compression };
            let what = Corruption::ChunkSize { compression: compression.into(), compressed, uncompressed };
            return Err(self.corrupt(body_at, what));
        }
        if !matches!(h.compression, "" | "zstd" | "lz4") {
            return Err(BagError::Compression { path: self.path.clone(), at, compression: h.compression.into() });
        }
        let limit = usize::try_from(limit).expect("at most MAX_RECORD_BYTES");
        let mut reader = LinearReader::new_with_options(
            LinearReaderOptions::default()
                .with_skip_start_magic(true)
                .with_skip_end_magic(true)
                .with_validate_chunk_crcs(true)
                .with_record_length_limit(limit),
        );
        // The whole checked record at once; a further read request is the end of it.
        let whole = frame.len() + body.len();
        let buf = reader.insert(whole);
        buf[..frame.len()].copy_from_slice(frame);
        buf[frame.len()..].copy_from_slice(body);
        reader.notify_read(whole);
        loop {
            match reader.next_event() {
                None => return Ok(()),
                Some(Ok(LinearReadEvent::ReadRequest(_))) => reader.notify_read(0),
                Some(Ok(LinearReadEvent::Record { opcode, data })) => {
                    self.record(opcode, data).map_err(|w| self.corrupt(body_at, w))?;
                }
                Some(Err(e)) => return Err(self.corrupt(body_at, Corruption::Chunk(e))),
            }
        }
    }
}

impl<R: Read + Seek> Iterator for FileMessages<R> {
    type Item = Result<BagMessage, BagError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(m) = self.pending.pop_front() {
                return Some(Ok(m));
            }
            if self.done {
                return None;
            }
            if let Err(e) = self.advance() {
                self.done = true;
                self.pending.clear();
                return Some(Err(e));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // tests fail loudly
    use super::*;

    #[test]
    fn crc32_matches_the_standard_check_value() {
        // The CRC-32 check value of "123456789" (zlib's crc32, IEEE 802.3).
        let mut c = Crc32::new();
        c.update(b"123456789");
        assert_eq!(c.finish(), 0xcbf4_3926);
    }

    #[test]
    fn fields_refuse_lengths_past_the_record() {
        // A string claiming 4 GiB in a 6-byte body: refused, nothing reserved.
        let body = [0xff, 0xff, 0xff, 0xff, b'a', b'b'];
        let e = Fields::new("schema", &body).string("name").unwrap_err();
        assert_eq!(e.to_string(), "schema record: name runs past the record");
        let mut f = Fields::new("x", &[1, 0, 0, 0, b'a', 2]);
        assert_eq!(f.string("s").unwrap(), "a");
        assert_eq!(f.rest(), [2]);
    }
}
