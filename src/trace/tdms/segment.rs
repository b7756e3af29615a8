//! Walking the segments of a TDMS file: lead-ins, metadata, and the layout of each segment's
//! raw data.
//!
//! Reference: NI, "TDMS File Format Internal Structure". A segment is a 28-byte lead-in (tag
//! `TDSm`, the ToC mask, the version, the offset of the next segment and of the raw data,
//! both counted from the end of the lead-in), then metadata when the ToC says so (objects
//! with their raw data index and properties), then raw data: whole chunks, each holding every
//! object of the segment's object list that has data, in list order, either one after the
//! other (contiguous) or value by value (interleaved). The object list carries over from the
//! previous segment unless `kTocNewObjList` is set; a raw data index of 0 repeats the
//! object's previous index, 0xFFFFFFFF means no data in this segment. A next-segment offset of
//! all ones (a writer that stopped) means "to the end of the file".
//!
//! Contract: the walk never allocates from a size in the file before checking it against the
//! file's length and [`MAX_METADATA_BYTES`](super::super::limits::MAX_METADATA_BYTES); a
//! segment reaching past the end of the file is a `Truncated` error, a bad tag or an
//! inconsistent index a `BadFile` error, DAQmx raw data an `UnsupportedData` error. The
//! caller's visitor sees each segment with raw data and may read from the reader (the walk
//! seeks to every lead-in itself). O(metadata bytes) time and memory per walk, plus the
//! visitor's work.

use std::collections::HashMap;
use std::io::{Read, Seek, SeekFrom};

use super::super::error::TraceError;
use super::super::limits::{MAX_METADATA_BYTES, shorten};
use super::types::{Cursor, DataType, FORMAT, Prop, bad};

const LEAD_IN: u64 = 28;
const TOC_META_DATA: u32 = 1 << 1;
const TOC_NEW_OBJ_LIST: u32 = 1 << 2;
const TOC_RAW_DATA: u32 = 1 << 3;
const TOC_INTERLEAVED: u32 = 1 << 5;
const TOC_BIG_ENDIAN: u32 = 1 << 6;
const TOC_DAQMX: u32 = 1 << 7;
const NO_DATA: u32 = 0xFFFF_FFFF;
const SAME_AS_BEFORE: u32 = 0;
const DAQMX_FORMAT_CHANGING: u32 = 0x6912_0000;
const DAQMX_DIGITAL_LINE: u32 = 0x6913_0000;

/// One object's raw data in a segment: its type and the values (and bytes) per chunk.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct RawIndex {
    pub dtype: DataType,
    pub count: u64,
    pub bytes: u64,
}

/// An object (root, group or channel) seen somewhere in the file.
#[derive(Debug, Clone)]
pub(super) struct Object {
    /// `[]` for the root, `[group]`, or `[group, channel]`.
    pub parts: Vec<String>,
    /// Its properties, the latest statement of each.
    pub props: Vec<(String, Prop)>,
    last_index: Option<RawIndex>,
}

impl Object {
    pub fn prop(&self, name: &str) -> Option<&Prop> {
        self.props.iter().find(|(n, _)| n == name).map(|(_, v)| v)
    }
}

/// The raw data of one segment, as the visitor sees it.
pub(super) struct Layout<'a> {
    /// File offset of the first chunk.
    pub data_start: u64,
    pub chunks: u64,
    pub chunk_bytes: u64,
    pub interleaved: bool,
    pub big_endian: bool,
    /// Objects with data, in storage order: (object id, index).
    pub entries: &'a [(usize, RawIndex)],
}

/// Every object of the file, by id; ids are in order of first appearance.
#[derive(Debug, Default)]
pub(super) struct Objects {
    pub list: Vec<Object>,
    by_path: HashMap<String, usize>,
}

impl Objects {
    pub fn find(&self, parts: &[&str]) -> Option<&Object> {
        self.list
            .iter()
            .find(|o| o.parts.iter().map(String::as_str).eq(parts.iter().copied()))
    }

    fn intern(&mut self, path: String, at: u64) -> Result<usize, TraceError> {
        if let Some(&id) = self.by_path.get(&path) {
            return Ok(id);
        }
        let parts = parse_path(&path).ok_or_else(|| {
            bad(format!(
                "object path {:?} at byte {at} is not of the form /'group'/'channel'",
                shorten(&path)
            ))
        })?;
        let id = self.list.len();
        self.list.push(Object {
            parts,
            props: Vec::new(),
            last_index: None,
        });
        self.by_path.insert(path, id);
        Ok(id)
    }
}

/// Splits `/'a'/'b''c'` into `["a", "b'c"]` (quotes inside names are doubled).
fn parse_path(path: &str) -> Option<Vec<String>> {
    if path == "/" {
        return Some(Vec::new());
    }
    let mut parts = Vec::new();
    let mut chars = path.chars().peekable();
    while let Some(c) = chars.next() {
        if c != '/' || chars.next() != Some('\'') {
            return None;
        }
        let mut name = String::new();
        loop {
            match chars.next()? {
                '\'' if chars.peek() == Some(&'\'') => {
                    chars.next();
                    name.push('\'');
                }
                '\'' => break,
                other => name.push(other),
            }
        }
        parts.push(name);
    }
    (parts.len() <= 2).then_some(parts)
}

fn truncated(detail: String) -> TraceError {
    TraceError::Truncated {
        format: FORMAT,
        detail,
    }
}

pub(super) fn read_at<R: Read + Seek>(
    r: &mut R,
    at: u64,
    buf: &mut [u8],
) -> Result<(), TraceError> {
    r.seek(SeekFrom::Start(at))
        .and_then(|_| r.read_exact(buf))
        .map_err(|e| match e.kind() {
            std::io::ErrorKind::UnexpectedEof => truncated(format!(
                "the file ends before byte {}",
                at + buf.len() as u64
            )),
            _ => TraceError::io("input", e),
        })
}

/// Walks every segment of a file of `file_len` bytes, collecting its objects, and calls
/// `visit` for each segment with raw data.
pub(super) fn walk<R, F>(reader: &mut R, file_len: u64, mut visit: F) -> Result<Objects, TraceError>
where
    R: Read + Seek,
    F: FnMut(&mut R, &Objects, &Layout<'_>) -> Result<(), TraceError>,
{
    let mut objects = Objects::default();
    // The current object list: (object id, its index in this segment if it has data).
    let mut current: Vec<(usize, Option<RawIndex>)> = Vec::new();
    let mut entries: Vec<(usize, RawIndex)> = Vec::new();
    let mut meta = Vec::new();
    let mut pos = 0u64;
    if file_len == 0 {
        return Err(TraceError::Empty {
            detail: "the TDMS file has no bytes".to_string(),
        });
    }
    while pos < file_len {
        if file_len - pos < LEAD_IN {
            return Err(truncated(format!(
                "the file ends inside the segment lead-in at byte {pos}"
            )));
        }
        let mut lead = [0u8; LEAD_IN as usize];
        read_at(reader, pos, &mut lead)?;
        if &lead[..4] != b"TDSm" {
            return Err(bad(format!(
                "no segment tag \"TDSm\" at byte {pos} (found {:?})",
                String::from_utf8_lossy(&lead[..4])
            )));
        }
        let toc = u32::from_le_bytes([lead[4], lead[5], lead[6], lead[7]]);
        let big_endian = toc & TOC_BIG_ENDIAN != 0;
        let word = |a: usize| {
            let mut b = [0u8; 8];
            b.copy_from_slice(&lead[a..a + 8]);
            if big_endian {
                u64::from_be_bytes(b)
            } else {
                u64::from_le_bytes(b)
            }
        };
        let (next_offset, raw_offset) = (word(12), word(20));
        let body = pos + LEAD_IN;
        let end = if next_offset == u64::MAX {
            file_len
        } else {
            match body.checked_add(next_offset) {
                Some(e) if e <= file_len => e,
                _ => {
                    return Err(truncated(format!(
                        "the segment at byte {pos} declares {next_offset} bytes after its \
                         lead-in, but the file ends {} bytes after it",
                        file_len - body
                    )));
                }
            }
        };
        if raw_offset > end - body {
            return Err(bad(format!(
                "the segment at byte {pos} puts its raw data {raw_offset} bytes after the \
                 lead-in, beyond the segment's end ({} bytes)",
                end - body
            )));
        }
        let data_start = body + raw_offset;
        if toc & TOC_META_DATA != 0 {
            if raw_offset > MAX_METADATA_BYTES {
                return Err(TraceError::UnsupportedData {
                    format: FORMAT,
                    detail: format!(
                        "the segment at byte {pos} has {raw_offset} bytes of metadata, more \
                         than the limit of {MAX_METADATA_BYTES}"
                    ),
                });
            }
            meta.clear();
            meta.resize(raw_offset as usize, 0);
            read_at(reader, body, &mut meta)?;
            let mut cur = Cursor::new(&meta, body, big_endian);
            if toc & TOC_NEW_OBJ_LIST != 0 {
                current.clear();
            }
            read_metadata(&mut cur, &mut objects, &mut current)?;
        }
        if toc & TOC_RAW_DATA != 0 {
            entries.clear();
            entries.extend(current.iter().filter_map(|&(id, ix)| ix.map(|ix| (id, ix))));
            let mut chunk_bytes = 0u64;
            for &(id, ix) in &entries {
                chunk_bytes = chunk_bytes.checked_add(ix.bytes).ok_or_else(|| {
                    bad(format!(
                        "the segment at byte {pos} declares more data than fits"
                    ))
                })?;
                if toc & TOC_DAQMX != 0 {
                    return Err(TraceError::UnsupportedData {
                        format: FORMAT,
                        detail: format!(
                            "DAQmx raw data (channel {}); save the file with scaled data",
                            objects.list[id].parts.join("/")
                        ),
                    });
                }
            }
            let raw_bytes = end - data_start;
            if chunk_bytes > 0 && raw_bytes > 0 {
                let interleaved = toc & TOC_INTERLEAVED != 0;
                if interleaved {
                    check_interleaved(&entries, &objects, pos)?;
                }
                if !raw_bytes.is_multiple_of(chunk_bytes) {
                    return Err(truncated(format!(
                        "the segment at byte {pos} holds {raw_bytes} bytes of raw data, not a \
                         whole number of its {chunk_bytes}-byte chunks"
                    )));
                }
                let layout = Layout {
                    data_start,
                    chunks: raw_bytes / chunk_bytes,
                    chunk_bytes,
                    interleaved,
                    big_endian,
                    entries: &entries,
                };
                visit(reader, &objects, &layout)?;
            }
        }
        if end == pos {
            break;
        }
        pos = end;
    }
    Ok(objects)
}

/// Interleaved data needs fixed-size types and the same count for every object.
fn check_interleaved(
    entries: &[(usize, RawIndex)],
    objects: &Objects,
    pos: u64,
) -> Result<(), TraceError> {
    let first = entries[0].1.count;
    for &(id, ix) in entries {
        let name = || objects.list[id].parts.join("/");
        if ix.dtype.size().is_none() || ix.dtype == DataType::STRING {
            return Err(TraceError::UnsupportedData {
                format: FORMAT,
                detail: format!("interleaved {} data (channel {})", ix.dtype.name(), name()),
            });
        }
        if ix.count != first {
            return Err(bad(format!(
                "the interleaved segment at byte {pos} gives channel {} {} values per chunk, \
                 the others {first}",
                name(),
                ix.count
            )));
        }
    }
    Ok(())
}

/// Parses one segment's metadata, updating the objects and the current object list.
fn read_metadata(
    cur: &mut Cursor<'_>,
    objects: &mut Objects,
    current: &mut Vec<(usize, Option<RawIndex>)>,
) -> Result<(), TraceError> {
    let count = cur.u32("the object count")?;
    for _ in 0..count {
        let at = cur.offset();
        let path = cur.string("an object path")?;
        let id = objects.intern(path, at)?;
        let index_len = cur.u32("a raw data index")?;
        let index = match index_len {
            NO_DATA => None,
            SAME_AS_BEFORE => Some(objects.list[id].last_index.ok_or_else(|| {
                bad(format!(
                    "object {} at byte {at} repeats a raw data index it never had",
                    objects.list[id].parts.join("/")
                ))
            })?),
            DAQMX_FORMAT_CHANGING | DAQMX_DIGITAL_LINE => {
                return Err(TraceError::UnsupportedData {
                    format: FORMAT,
                    detail: format!(
                        "DAQmx raw data (object {}); save the file with scaled data",
                        objects.list[id].parts.join("/")
                    ),
                });
            }
            _ => Some(read_index(cur, objects, id, at)?),
        };
        if let Some(ix) = index {
            objects.list[id].last_index = Some(ix);
        }
        let props = cur.u32("a property count")?;
        for _ in 0..props {
            let name = cur.string("a property name")?;
            let ty = DataType(cur.u32("a property type")?);
            let value = cur.prop(ty, &name)?;
            let obj = &mut objects.list[id];
            match obj.props.iter_mut().find(|(n, _)| *n == name) {
                Some(slot) => slot.1 = value,
                None => obj.props.push((name, value)),
            }
        }
        match current.iter_mut().find(|(i, _)| *i == id) {
            Some(slot) => slot.1 = index,
            None => current.push((id, index)),
        }
    }
    Ok(())
}

fn read_index(
    cur: &mut Cursor<'_>,
    objects: &Objects,
    id: usize,
    at: u64,
) -> Result<RawIndex, TraceError> {
    let name = || objects.list[id].parts.join("/");
    let dtype = DataType(cur.u32("a raw data index")?);
    let dims = cur.u32("a raw data index")?;
    let count = cur.u64("a raw data index")?;
    if dims != 1 {
        return Err(bad(format!(
            "object {} at byte {at} has array dimension {dims}; TDMS data is one-dimensional",
            name()
        )));
    }
    let bytes = match dtype.size() {
        _ if dtype == DataType::STRING => cur.u64("a raw data index")?,
        Some(size) => count.checked_mul(size).ok_or_else(|| {
            bad(format!(
                "object {} at byte {at} declares {count} values",
                name()
            ))
        })?,
        None => {
            return Err(TraceError::UnsupportedData {
                format: FORMAT,
                detail: format!(
                    "object {} has data of {}, whose size this reader does not know",
                    name(),
                    dtype.name()
                ),
            });
        }
    };
    Ok(RawIndex {
        dtype,
        count,
        bytes,
    })
}
