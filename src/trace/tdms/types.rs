//! TDMS data type codes, their sizes, property values, and a bounds-checked cursor over a
//! segment's metadata.
//!
//! Reference: NI, "TDMS File Format Internal Structure" (tdsDataType enumeration; property
//! encoding: name string, u32 type code, value; strings as a u32 byte length followed by
//! UTF-8). Every length read from the file is checked against the bytes that remain before
//! anything is allocated for it. O(1) per value.

use super::super::error::TraceError;

/// The format name in messages.
pub(super) const FORMAT: &str = "TDMS";

/// A `tdsDataType` code.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct DataType(pub u32);

impl DataType {
    pub const I8: DataType = DataType(1);
    pub const I16: DataType = DataType(2);
    pub const I32: DataType = DataType(3);
    pub const I64: DataType = DataType(4);
    pub const U8: DataType = DataType(5);
    pub const U16: DataType = DataType(6);
    pub const U32: DataType = DataType(7);
    pub const U64: DataType = DataType(8);
    pub const F32: DataType = DataType(9);
    pub const F64: DataType = DataType(10);
    pub const F128: DataType = DataType(11);
    pub const F32_UNIT: DataType = DataType(0x19);
    pub const F64_UNIT: DataType = DataType(0x1A);
    pub const F128_UNIT: DataType = DataType(0x1B);
    pub const STRING: DataType = DataType(0x20);
    pub const BOOL: DataType = DataType(0x21);
    pub const TIMESTAMP: DataType = DataType(0x44);
    pub const COMPLEX8: DataType = DataType(0x08_000C);
    pub const COMPLEX16: DataType = DataType(0x10_000D);

    /// Bytes per value of a fixed-size type; `None` for strings and unknown codes.
    pub fn size(self) -> Option<u64> {
        Some(match self {
            Self::I8 | Self::U8 | Self::BOOL => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 | Self::F32_UNIT => 4,
            Self::I64 | Self::U64 | Self::F64 | Self::F64_UNIT | Self::COMPLEX8 => 8,
            Self::F128 | Self::F128_UNIT | Self::TIMESTAMP | Self::COMPLEX16 => 16,
            _ => return None,
        })
    }

    /// Whether every value converts to f64 exactly (the types a trace is read from).
    pub fn is_sample_type(self) -> bool {
        matches!(
            self,
            Self::I8
                | Self::I16
                | Self::I32
                | Self::U8
                | Self::U16
                | Self::U32
                | Self::F32
                | Self::F64
                | Self::F32_UNIT
                | Self::F64_UNIT
        )
    }

    /// A name for messages.
    pub fn name(self) -> String {
        match self {
            Self::I8 => "int8".into(),
            Self::I16 => "int16".into(),
            Self::I32 => "int32".into(),
            Self::I64 => "int64".into(),
            Self::U8 => "uint8".into(),
            Self::U16 => "uint16".into(),
            Self::U32 => "uint32".into(),
            Self::U64 => "uint64".into(),
            Self::F32 | Self::F32_UNIT => "float32".into(),
            Self::F64 | Self::F64_UNIT => "float64".into(),
            Self::F128 | Self::F128_UNIT => "extended float".into(),
            Self::STRING => "string".into(),
            Self::BOOL => "boolean".into(),
            Self::TIMESTAMP => "timestamp".into(),
            Self::COMPLEX8 => "complex64".into(),
            Self::COMPLEX16 => "complex128".into(),
            DataType(code) => format!("type code {code:#x}"),
        }
    }
}

/// The types a sample channel may have, for messages.
pub(super) const SUPPORTED: &str =
    "supported are float32, float64, int8, int16, int32, uint8, uint16 and uint32";

/// A property value, as far as the reader needs it.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum Prop {
    /// Any numeric property (integers convert exactly up to 2^53, enough for counts).
    Num(f64),
    /// A string property.
    Str(String),
    /// A timestamp, boolean or complex value (kept only as present).
    Other,
}

/// A malformed-file error.
pub(super) fn bad(detail: String) -> TraceError {
    TraceError::BadFile {
        format: FORMAT,
        detail,
    }
}

/// Reads little- or big-endian values from a byte slice (one segment's metadata), failing
/// with the byte offset in the file when the slice ends early.
pub(super) struct Cursor<'a> {
    buf: &'a [u8],
    pos: usize,
    /// File offset of `buf[0]`, for messages.
    base: u64,
    big_endian: bool,
}

impl<'a> Cursor<'a> {
    pub fn new(buf: &'a [u8], base: u64, big_endian: bool) -> Self {
        Cursor {
            buf,
            pos: 0,
            base,
            big_endian,
        }
    }

    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], TraceError> {
        if self.buf.len() - self.pos < n {
            return Err(bad(format!(
                "the metadata ends inside {what} at byte {}",
                self.base + self.pos as u64
            )));
        }
        let out = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(out)
    }

    fn array<const N: usize>(&mut self, what: &str) -> Result<[u8; N], TraceError> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N, what)?);
        if self.big_endian {
            a.reverse();
        }
        Ok(a)
    }

    pub fn u32(&mut self, what: &str) -> Result<u32, TraceError> {
        Ok(u32::from_le_bytes(self.array(what)?))
    }

    pub fn u64(&mut self, what: &str) -> Result<u64, TraceError> {
        Ok(u64::from_le_bytes(self.array(what)?))
    }

    /// A length-prefixed UTF-8 string (invalid sequences replaced).
    pub fn string(&mut self, what: &str) -> Result<String, TraceError> {
        let len = self.u32(what)? as usize;
        Ok(String::from_utf8_lossy(self.take(len, what)?).into_owned())
    }

    /// A property value of type `ty`.
    pub fn prop(&mut self, ty: DataType, name: &str) -> Result<Prop, TraceError> {
        let what = "a property value";
        let num = |b: [u8; 8]| Prop::Num(f64::from_le_bytes(b));
        Ok(match ty {
            DataType::STRING => Prop::Str(self.string(what)?),
            DataType::I8 => Prop::Num(f64::from(self.take(1, what)?[0] as i8)),
            DataType::U8 => Prop::Num(f64::from(self.take(1, what)?[0])),
            DataType::I16 => Prop::Num(f64::from(i16::from_le_bytes(self.array(what)?))),
            DataType::U16 => Prop::Num(f64::from(u16::from_le_bytes(self.array(what)?))),
            DataType::I32 => Prop::Num(f64::from(i32::from_le_bytes(self.array(what)?))),
            DataType::U32 => Prop::Num(f64::from(self.u32(what)?)),
            DataType::I64 => Prop::Num(i64::from_le_bytes(self.array(what)?) as f64),
            DataType::U64 => Prop::Num(self.u64(what)? as f64),
            DataType::F32 | DataType::F32_UNIT => {
                Prop::Num(f64::from(f32::from_le_bytes(self.array(what)?)))
            }
            DataType::F64 | DataType::F64_UNIT => num(self.array(what)?),
            other => match other.size() {
                Some(n) => {
                    self.take(n as usize, what)?;
                    Prop::Other
                }
                None => {
                    return Err(TraceError::UnsupportedData {
                        format: FORMAT,
                        detail: format!(
                            "property {:?} has {}, which this reader cannot skip",
                            super::super::limits::shorten(name),
                            other.name()
                        ),
                    });
                }
            },
        })
    }

    /// The file offset of the next byte.
    pub fn offset(&self) -> u64 {
        self.base + self.pos as u64
    }
}

/// Decodes `n` values of a sample type from `bytes` into f64, appending to `out` with
/// `convert` applied (the NI scaling, then the unit factor).
pub(super) fn decode(
    ty: DataType,
    bytes: &[u8],
    big_endian: bool,
    out: &mut Vec<f64>,
    convert: &impl Fn(f64) -> f64,
) {
    macro_rules! run {
        ($t:ty, $n:expr) => {{
            out.extend(bytes.chunks_exact($n).map(|c| {
                let a: [u8; $n] = c.try_into().unwrap_or([0; $n]);
                let v = if big_endian {
                    <$t>::from_be_bytes(a)
                } else {
                    <$t>::from_le_bytes(a)
                };
                convert(f64::from(v))
            }))
        }};
    }
    match ty {
        DataType::I8 => run!(i8, 1),
        DataType::U8 => run!(u8, 1),
        DataType::I16 => run!(i16, 2),
        DataType::U16 => run!(u16, 2),
        DataType::I32 => run!(i32, 4),
        DataType::U32 => run!(u32, 4),
        DataType::F32 | DataType::F32_UNIT => run!(f32, 4),
        DataType::F64 | DataType::F64_UNIT => run!(f64, 8),
        _ => {}
    }
}
