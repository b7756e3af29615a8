//! JSON traces into a [`Trace`].
//!
//! Shape: an object `{"rate_hz": 100000, "unit": "nm", "scale_nm_per_v": 52.1,
//! "samples": [..]}` in which every field but `samples` is optional (`null` counts as
//! absent, unknown fields are ignored), or a bare array of samples. `unit` is `nm`, `um` or
//! `V` (case-insensitive). The file's fields and the options merge by the rule in
//! [`meta`](super::meta): an option fills a field the file leaves out, and a field stated in
//! both with different values is a conflict error.
//!
//! Streaming: serde_json reads from a buffered reader and a hand-written visitor pushes the
//! samples straight into one vector (reserved from the input size when known), so no JSON
//! tree or text copy is built; errors carry serde_json's line and column. O(bytes) time,
//! O(samples) memory.

use std::fmt;
use std::io::BufRead;

use serde::de::{self, DeserializeSeed, IgnoredAny, MapAccess, SeqAccess, Visitor};

use super::error::TraceError;
use super::limits;
use super::meta::{self, FileMeta};
use super::options::ReadOptions;
use super::{Format, Source, Trace};

/// Bytes per sample assumed when reserving from the input size (a 17-digit number and a
/// comma is about 20 bytes; shorter numbers only mean the vector grows once or twice).
const BYTES_PER_SAMPLE: u64 = 20;

/// The parsed document before validation.
#[derive(Default)]
struct Doc {
    rate_hz: Option<f64>,
    unit: Option<String>,
    scale_nm_per_v: Option<f64>,
    samples: Option<Vec<f64>>,
}

struct DocSeed {
    reserve: usize,
}

impl<'de> DeserializeSeed<'de> for DocSeed {
    type Value = Doc;

    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<Doc, D::Error> {
        d.deserialize_any(self)
    }
}

impl<'de> Visitor<'de> for DocSeed {
    type Value = Doc;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str(r#"an object {"rate_hz": .., "samples": [..]} or an array of samples"#)
    }

    fn visit_seq<A: SeqAccess<'de>>(self, seq: A) -> Result<Doc, A::Error> {
        let samples = SamplesSeed {
            reserve: self.reserve,
        }
        .visit_seq(seq)?;
        Ok(Doc {
            samples: Some(samples),
            ..Doc::default()
        })
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Doc, A::Error> {
        let mut doc = Doc::default();
        while let Some(key) = map.next_key::<String>()? {
            match key.as_str() {
                "rate_hz" => set_once(&mut doc.rate_hz, map.next_value()?, "rate_hz")?,
                "unit" => set_once(&mut doc.unit, map.next_value()?, "unit")?,
                "scale_nm_per_v" => {
                    set_once(&mut doc.scale_nm_per_v, map.next_value()?, "scale_nm_per_v")?
                }
                "samples" => {
                    if doc.samples.is_some() {
                        return Err(de::Error::duplicate_field("samples"));
                    }
                    doc.samples = Some(map.next_value_seed(SamplesSeed {
                        reserve: self.reserve,
                    })?);
                }
                _ => {
                    map.next_value::<IgnoredAny>()?;
                }
            }
        }
        Ok(doc)
    }
}

fn set_once<T, E: de::Error>(
    slot: &mut Option<T>,
    value: Option<T>,
    name: &'static str,
) -> Result<(), E> {
    if slot.is_some() {
        return Err(E::duplicate_field(name));
    }
    *slot = value;
    Ok(())
}

struct SamplesSeed {
    reserve: usize,
}

impl<'de> DeserializeSeed<'de> for SamplesSeed {
    type Value = Vec<f64>;

    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<Vec<f64>, D::Error> {
        d.deserialize_seq(self)
    }
}

impl<'de> Visitor<'de> for SamplesSeed {
    type Value = Vec<f64>;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("an array of numbers")
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Vec<f64>, A::Error> {
        let mut v = Vec::with_capacity(self.reserve);
        while let Some(x) = seq.next_element::<f64>()? {
            v.push(x);
        }
        Ok(v)
    }
}

fn json_error(e: serde_json::Error, place: &str) -> TraceError {
    if e.is_io() {
        let kind = std::io::Error::from(e);
        return TraceError::io(place, kind);
    }
    // serde_json's message ends in " at line L column C"; the variant carries those already.
    let text = e.to_string();
    // A message may quote the input (a long string where a number belongs).
    let detail = match text.rfind(" at line ") {
        Some(p) => limits::bounded(&text[..p]),
        None => limits::bounded(&text),
    };
    TraceError::BadJson {
        line: e.line(),
        column: e.column(),
        detail,
    }
}

/// Reads a JSON trace.
pub(crate) fn read_json<R: BufRead>(
    reader: R,
    opts: &ReadOptions,
    name: Option<String>,
) -> Result<Trace, TraceError> {
    let place = name.clone().unwrap_or_else(|| "input".into());
    let reserve = opts
        .size_hint_bytes
        .map_or(0, |b| (b / BYTES_PER_SAMPLE) as usize);
    let mut de = serde_json::Deserializer::from_reader(reader);
    let doc = DocSeed { reserve }
        .deserialize(&mut de)
        .and_then(|d| de.end().map(|()| d))
        .map_err(|e| json_error(e, &place))?;

    let mut file = FileMeta::default();
    if let Some(r) = doc.rate_hz {
        file.set_rate(r, "the JSON field rate_hz".into())?;
    }
    if let Some(u) = &doc.unit {
        let unit = u.parse().map_err(|_| TraceError::UnknownUnit {
            text: limits::shorten(u),
            place: "the JSON field unit".into(),
        })?;
        file.set_unit(unit, "the JSON field unit".into())?;
    }
    if let Some(s) = doc.scale_nm_per_v {
        file.set_scale(s, "the JSON field scale_nm_per_v".into())?;
    }
    let resolved = meta::resolve(&file, opts)?;
    let Some(mut samples) = doc.samples else {
        return Err(TraceError::Empty {
            detail: "the JSON object has no \"samples\" field".to_string(),
        });
    };
    meta::check_count(samples.len(), opts, || {
        "the samples array is empty".to_string()
    })?;
    let rate_hz = meta::require_rate(&resolved, "the JSON file")?;
    for (i, x) in samples.iter_mut().enumerate() {
        *x *= resolved.factor_to_nm;
        if !limits::sample_in_range(*x) {
            return Err(limits::sample_error(*x, i, None));
        }
    }
    meta::trim_capacity(&mut samples);
    let source = Source {
        format: Some(Format::Json),
        column: None,
        name,
    };
    meta::finish_trace(samples, rate_hz, &resolved, source, opts, || {
        "the samples array is empty".to_string()
    })
}
