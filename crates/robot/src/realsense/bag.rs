//! The ROS1 bag v2.0 container (what older RealSense Viewers record): the magic line
//! `#ROSBAG V2.0\n`, then records, each a u32 header length, header fields (u32 length,
//! `name=value`), a u32 data length and the data (all little-endian). Op codes: bag header
//! 0x03, chunk 0x05 (holding connection 0x07 and message data 0x02 records), index 0x04,
//! chunk info 0x06. Chunks are uncompressed or LZ4 (the LZ4 frame format, what
//! librealsense's recorder writes by default); bz2 is refused with a typed error.
//! Only the records are read (the index is derived data): every length
//! is checked against the bytes left, so a truncated or damaged file is a
//! [`CameraError::BadBag`], never a panic or an allocation the file cannot back.

use std::collections::HashMap;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use super::error::CameraError;

/// The first bytes of a ROS1 bag v2.0.
pub const MAGIC: &[u8] = b"#ROSBAG V2.0\n";

const OP_MESSAGE: u8 = 0x02;
const OP_BAG_HEADER: u8 = 0x03;
const OP_CHUNK: u8 = 0x05;
const OP_CONNECTION: u8 = 0x07;

/// One message of the bag, not yet read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BagMessage {
    /// The connection (topic) it was published on.
    pub conn: u32,
    /// Bag (receive) time, ns.
    pub time_ns: i64,
    /// The LZ4 chunk holding it (an index into the bag's compressed chunks), `None` where
    /// it lies uncompressed in the file.
    pub chunk: Option<u32>,
    /// Offset of its serialized bytes in the file, or in its decompressed chunk.
    pub offset: u64,
    /// Length of its serialized bytes.
    pub len: u32,
}

/// An opened bag: its connections (topic and type) and the messages of each topic, in
/// bag-time order; message bytes are read on demand.
pub struct Bag {
    path: PathBuf,
    file: File,
    /// Topic -> message type (`sensor_msgs/Image`), of each connection.
    pub types: HashMap<String, String>,
    /// Topic -> the lowest connection id on it.
    pub topics: HashMap<String, i64>,
    /// Every message, in bag-time order (file order among equal times).
    pub messages: Vec<BagMessage>,
    conn_topic: HashMap<u32, String>,
    /// LZ4 chunks: (data offset, compressed length, decompressed size).
    lz4_chunks: Vec<(u64, u64, u32)>,
}

/// `name=value` header fields of one record.
struct Fields<'a>(Vec<(&'a [u8], &'a [u8])>);

impl<'a> Fields<'a> {
    fn get(&self, name: &str) -> Option<&'a [u8]> {
        self.0
            .iter()
            .find(|(n, _)| *n == name.as_bytes())
            .map(|(_, v)| *v)
    }
}

fn le_u32(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(at..at + 4)?.try_into().ok()?))
}

fn parse_fields(b: &[u8]) -> Result<Fields<'_>, String> {
    let mut out = Vec::new();
    let mut at = 0;
    while at < b.len() {
        let n = le_u32(b, at).ok_or("header field length cut short")? as usize;
        let field = b
            .get(at + 4..)
            .and_then(|r| r.get(..n))
            .ok_or_else(|| format!("header field of {n} bytes runs past its header"))?;
        let eq = field
            .iter()
            .position(|&c| c == b'=')
            .ok_or("header field without '='")?;
        out.push((&field[..eq], &field[eq + 1..]));
        at += 4 + n;
    }
    Ok(Fields(out))
}

fn field_u32(f: &Fields, name: &str) -> Result<u32, String> {
    f.get(name)
        .and_then(|v| le_u32(v, 0).filter(|_| v.len() == 4))
        .ok_or_else(|| format!("record lacks a 4-byte `{name}` field"))
}

fn field_op(f: &Fields) -> Result<u8, String> {
    match f.get("op") {
        Some([op]) => Ok(*op),
        _ => Err("record lacks a 1-byte `op` field".into()),
    }
}

/// ROS time (u32 sec, u32 nsec) as ns.
fn field_time(f: &Fields) -> Result<i64, String> {
    let v = f
        .get("time")
        .filter(|v| v.len() == 8)
        .ok_or("message record lacks an 8-byte `time` field")?;
    let (s, ns) = (le_u32(v, 0).unwrap_or(0), le_u32(v, 4).unwrap_or(0));
    Ok(s as i64 * 1_000_000_000 + ns as i64)
}

fn field_str(f: &Fields, name: &str) -> Result<String, String> {
    let v = f
        .get(name)
        .ok_or_else(|| format!("record lacks `{name}`"))?;
    String::from_utf8(v.to_vec()).map_err(|_| format!("`{name}` is not UTF-8"))
}

/// One record inside a byte buffer: (header, data, end offset).
fn record_at(b: &[u8], at: usize) -> Result<(&[u8], &[u8], usize), String> {
    let hl = le_u32(b, at).ok_or("record header length cut short")? as usize;
    let h = b
        .get(at + 4..)
        .and_then(|r| r.get(..hl))
        .ok_or_else(|| format!("record header of {hl} bytes runs past the end"))?;
    let dat = at + 4 + hl;
    let dl = le_u32(b, dat).ok_or("record data length cut short")? as usize;
    let d = b
        .get(dat + 4..)
        .and_then(|r| r.get(..dl))
        .ok_or_else(|| format!("record data of {dl} bytes runs past the end"))?;
    Ok((h, d, dat + 4 + dl))
}

impl Bag {
    /// Reads the bag's records: connections and message positions.
    pub fn open(path: &Path) -> Result<Bag, CameraError> {
        let p = path.to_path_buf();
        // A FIFO or folder is refused before it is opened (a FIFO would block the open).
        let mut file =
            citrus_core::fs::open_input(path, u64::MAX).map_err(|e| CameraError::input(path, e))?;
        let size = file
            .metadata()
            .map_err(|e| CameraError::Open {
                path: p.clone(),
                detail: e.to_string(),
            })?
            .len();
        let mut bag = Bag {
            path: p,
            file: file.try_clone().map_err(|e| CameraError::Open {
                path: path.to_path_buf(),
                detail: e.to_string(),
            })?,
            types: HashMap::new(),
            topics: HashMap::new(),
            messages: Vec::new(),
            conn_topic: HashMap::new(),
            lz4_chunks: Vec::new(),
        };
        let mut magic = [0u8; MAGIC.len()];
        file.read_exact(&mut magic)
            .ok()
            .filter(|_| magic == MAGIC)
            .ok_or_else(|| bag.bad(0, "no `#ROSBAG V2.0` magic line"))?;
        let mut at = MAGIC.len() as u64;
        let mut index_pos = None;
        while at < size {
            let (header, data_len, data_at) = bag.top_record(&mut file, at, size)?;
            let f = parse_fields(&header).map_err(|e| bag.bad(at, e))?;
            let op = field_op(&f).map_err(|e| bag.bad(at, e))?;
            match op {
                OP_BAG_HEADER => {
                    let v = f.get("index_pos").filter(|v| v.len() == 8);
                    let v = v.ok_or_else(|| bag.bad(at, "bag header lacks `index_pos`"))?;
                    index_pos = Some(u64::from_le_bytes(v.try_into().unwrap_or([0; 8])));
                }
                OP_CHUNK => {
                    let compression = field_str(&f, "compression").map_err(|e| bag.bad(at, e))?;
                    let lz4 = match compression.as_str() {
                        "none" => false,
                        "lz4" => true,
                        _ => {
                            return Err(CameraError::UnsupportedCompression {
                                path: bag.path.clone(),
                                at,
                                compression,
                            });
                        }
                    };
                    let mut chunk = vec![0u8; data_len as usize];
                    file.seek(SeekFrom::Start(data_at))
                        .and_then(|_| file.read_exact(&mut chunk))
                        .map_err(|e| bag.bad(data_at, e))?;
                    if lz4 {
                        let size = field_u32(&f, "size").map_err(|e| bag.bad(at, e))?;
                        let plain = bag.unlz4(&chunk, size, at)?;
                        let id = bag.lz4_chunks.len() as u32;
                        bag.lz4_chunks.push((data_at, data_len, size));
                        bag.chunk(&plain, data_at, Some(id))?;
                    } else {
                        bag.chunk(&chunk, data_at, None)?;
                    }
                }
                OP_CONNECTION => {
                    let mut d = vec![0u8; data_len as usize];
                    file.seek(SeekFrom::Start(data_at))
                        .and_then(|_| file.read_exact(&mut d))
                        .map_err(|e| bag.bad(data_at, e))?;
                    bag.connection(&f, &d).map_err(|e| bag.bad(at, e))?;
                }
                // Index and chunk-info records repeat what the chunks hold.
                _ => {}
            }
            at = data_at + data_len;
        }
        // A bag cut at a record boundary still lacks what its header points to.
        match index_pos {
            None => return Err(bag.bad(at, "no bag header record (truncated?)")),
            Some(i) if i > size || i < MAGIC.len() as u64 => {
                return Err(bag.bad(
                    size,
                    format!("the index is at byte {i}, the file has {size} (truncated?)"),
                ));
            }
            Some(_) => {}
        }
        if let Some(m) = bag
            .messages
            .iter()
            .find(|m| !bag.conn_topic.contains_key(&m.conn))
        {
            return Err(bag.bad(
                m.offset,
                format!("message on unknown connection {}", m.conn),
            ));
        }
        bag.messages.sort_by_key(|m| m.time_ns);
        Ok(bag)
    }

    fn bad(&self, at: u64, detail: impl ToString) -> CameraError {
        CameraError::BadBag {
            path: self.path.clone(),
            at,
            detail: detail.to_string(),
        }
    }

    /// A top-level record at `at`: its header bytes, data length and data offset.
    fn top_record(
        &self,
        file: &mut File,
        at: u64,
        size: u64,
    ) -> Result<(Vec<u8>, u64, u64), CameraError> {
        let mut n = [0u8; 4];
        let cut = |what: &str, need: u64| {
            self.bad(
                at,
                format!(
                    "{what} needs {need} bytes, {} are left (truncated?)",
                    size - at.min(size)
                ),
            )
        };
        if size - at < 4 {
            return Err(cut("record header length", 4));
        }
        file.seek(SeekFrom::Start(at))
            .and_then(|_| file.read_exact(&mut n))
            .map_err(|e| self.bad(at, e))?;
        let hl = u32::from_le_bytes(n) as u64;
        if size - at - 4 < hl + 4 {
            return Err(cut("record header", hl + 4));
        }
        let mut header = vec![0u8; hl as usize];
        file.read_exact(&mut header)
            .and_then(|_| file.read_exact(&mut n))
            .map_err(|e| self.bad(at, e))?;
        let dl = u32::from_le_bytes(n) as u64;
        let data_at = at + 8 + hl;
        if size - data_at < dl {
            return Err(self.bad(
                at,
                format!(
                    "record data needs {dl} bytes, {} are left (truncated?)",
                    size - data_at
                ),
            ));
        }
        Ok((header, dl, data_at))
    }

    fn connection(&mut self, f: &Fields, data: &[u8]) -> Result<(), String> {
        let id = field_u32(f, "conn")?;
        let topic = field_str(f, "topic")?;
        let d = parse_fields(data)?;
        let typ = field_str(&d, "type")?;
        self.types.insert(topic.clone(), typ);
        let e = self.topics.entry(topic.clone()).or_insert(id as i64);
        *e = (*e).min(id as i64);
        self.conn_topic.insert(id, topic);
        Ok(())
    }

    /// The connection and message records of an uncompressed chunk starting at `base`.
    fn chunk(&mut self, chunk: &[u8], base: u64, lz4: Option<u32>) -> Result<(), CameraError> {
        let mut at = 0;
        while at < chunk.len() {
            let pos = base + at as u64;
            let (h, d, end) = record_at(chunk, at).map_err(|e| self.bad(pos, e))?;
            let f = parse_fields(h).map_err(|e| self.bad(pos, e))?;
            match field_op(&f).map_err(|e| self.bad(pos, e))? {
                OP_CONNECTION => self.connection(&f, d).map_err(|e| self.bad(pos, e))?,
                OP_MESSAGE => {
                    let conn = field_u32(&f, "conn").map_err(|e| self.bad(pos, e))?;
                    let time_ns = field_time(&f).map_err(|e| self.bad(pos, e))?;
                    let inner = (end - d.len()) as u64;
                    self.messages.push(BagMessage {
                        conn,
                        time_ns,
                        chunk: lz4,
                        offset: if lz4.is_some() { inner } else { base + inner },
                        len: d.len() as u32,
                    });
                }
                op => return Err(self.bad(pos, format!("record op {op:#04x} inside a chunk"))),
            }
            at = end;
        }
        Ok(())
    }

    /// An LZ4-frame chunk, decompressed to exactly its `size` bytes (read at most one
    /// byte more, so a lying size cannot make it allocate without bound).
    fn unlz4(&self, data: &[u8], size: u32, at: u64) -> Result<Vec<u8>, CameraError> {
        let mut out = Vec::with_capacity((size as usize).min(data.len().saturating_mul(255)));
        lz4_flex::frame::FrameDecoder::new(data)
            .take(size as u64 + 1)
            .read_to_end(&mut out)
            .map_err(|e| self.bad(at, format!("LZ4 chunk does not decompress: {e}")))?;
        if out.len() != size as usize {
            return Err(self.bad(
                at,
                format!(
                    "LZ4 chunk decompresses to {} bytes, its header says {size}",
                    out.len()
                ),
            ));
        }
        Ok(out)
    }

    /// The topic a message was published on.
    pub fn topic_of(&self, m: &BagMessage) -> &str {
        self.conn_topic.get(&m.conn).map_or("", String::as_str)
    }

    /// (index in [`Bag::messages`], message) of one topic, in bag-time order.
    pub fn on_topic<'a>(
        &'a self,
        topic: &'a str,
    ) -> impl Iterator<Item = (usize, BagMessage)> + 'a {
        self.messages
            .iter()
            .enumerate()
            .filter(move |(_, m)| self.topic_of(m) == topic)
            .map(|(i, m)| (i, *m))
    }

    /// The bag's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The serialized bytes of message `index` of [`Bag::messages`].
    pub fn read(&self, index: usize) -> Result<Vec<u8>, CameraError> {
        self.read_prefix(index, usize::MAX)
    }

    /// At most the first `max` serialized bytes of message `index`.
    pub fn read_prefix(&self, index: usize, max: usize) -> Result<Vec<u8>, CameraError> {
        let m = self.messages.get(index).ok_or_else(|| {
            self.bad(
                0,
                format!(
                    "message {index} requested, the bag has {}",
                    self.messages.len()
                ),
            )
        })?;
        let n = (m.len as usize).min(max);
        if let Some(c) = m.chunk {
            // Compressed: the chunk is decompressed again (bounded by its stated size).
            let &(at, len, size) = self
                .lz4_chunks
                .get(c as usize)
                .ok_or_else(|| self.bad(0, format!("no compressed chunk {c}")))?;
            let mut data = vec![0u8; len as usize];
            let mut f = &self.file;
            f.seek(SeekFrom::Start(at))
                .and_then(|_| f.read_exact(&mut data))
                .map_err(|e| self.bad(at, e))?;
            let plain = self.unlz4(&data, size, at)?;
            let start = m.offset as usize;
            return plain
                .get(start..start + n)
                .map(<[u8]>::to_vec)
                .ok_or_else(|| self.bad(at, "message past its chunk's end"));
        }
        let mut buf = vec![0u8; n];
        // `&File` reads without `&mut self`; each read seeks first.
        let mut f = &self.file;
        f.seek(SeekFrom::Start(m.offset))
            .and_then(|_| f.read_exact(&mut buf))
            .map_err(|e| self.bad(m.offset, e))?;
        Ok(buf)
    }

    /// The first message of a topic: (index, bytes).
    pub fn first(&self, topic: &str) -> Result<Option<(usize, Vec<u8>)>, CameraError> {
        match self.on_topic(topic).next() {
            None => Ok(None),
            Some((i, _)) => Ok(Some((i, self.read(i)?))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field(name: &str, v: &[u8]) -> Vec<u8> {
        let mut f = ((name.len() + 1 + v.len()) as u32).to_le_bytes().to_vec();
        f.extend(name.as_bytes());
        f.push(b'=');
        f.extend(v);
        f
    }

    #[test]
    fn records_and_fields_are_bounded() {
        let h = [field("op", &[2]), field("conn", &7u32.to_le_bytes())].concat();
        let f = parse_fields(&h).unwrap();
        assert_eq!(field_op(&f), Ok(2));
        assert_eq!(field_u32(&f, "conn"), Ok(7));
        assert!(field_u32(&f, "size").is_err());
        // A field length past its header.
        let mut bad = h.clone();
        bad[0] = 200;
        assert!(parse_fields(&bad).is_err());
        let mut rec = (h.len() as u32).to_le_bytes().to_vec();
        rec.extend(&h);
        rec.extend(3u32.to_le_bytes());
        rec.extend([1, 2, 3]);
        let (hh, d, end) = record_at(&rec, 0).unwrap();
        assert_eq!((hh, d, end), (&h[..], &[1u8, 2, 3][..], rec.len()));
        assert!(record_at(&rec[..rec.len() - 1], 0).is_err());
        assert!(record_at(&rec[..6], 0).is_err());
        assert!(record_at(&[0xff, 0xff, 0xff, 0xff], 0).is_err());
    }
}
