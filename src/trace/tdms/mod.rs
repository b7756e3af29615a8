//! NI TDMS files (LabVIEW, DAQmx) into a [`Trace`](super::Trace): one channel, chosen by
//! `group/channel` or its bare name.
//!
//! Reference: NI, "TDMS File Format Internal Structure" (segments, ToC flags, metadata, raw
//! data index, contiguous and interleaved raw data), checked against files written by npTDMS
//! (tests/data/formats). The segment walk is in [`segment`], data types and the metadata
//! cursor in [`types`], the NI linear scale in [`scale`].
//!
//! Contract: the channel is `column` ([`channels`](super::channels) for the naming rule;
//! without one, a file with a single channel). Its values (float32, float64, int8/16/32,
//! uint8/16/32, little- or big-endian, from any number of segments) are scaled by the NI
//! linear scale when the file states one, then converted to nm by the unit rule of
//! [`meta`](super::meta): the channel's `unit_string` states the unit when it is nm, um or V
//! (other units state nothing). The rate is `1 / wf_increment` of the channel; without that
//! property the options must give it. Channels of other types (strings, timestamps, int64,
//! DAQmx raw data) are refused when chosen; a truncated or inconsistent file is an error
//! naming the byte offset, never a panic.
//!
//! Cost: two walks over the segments' lead-ins and metadata (the first finds the channels and
//! their lengths, the second reads the chosen channel, seeking past everything else), so
//! O(metadata + chosen channel's bytes) time; memory O(metadata of one segment + objects) plus
//! the samples, reserved exactly from the lengths of the first walk (bounded by the file's
//! size) and a 1 MiB read buffer.

mod scale;
mod segment;
mod types;

use std::io::{Read, Seek, SeekFrom};

use super::channels;
use super::error::TraceError;
use super::limits;
use super::meta::{self, FileMeta};
use super::options::ReadOptions;
use super::{Format, Source, Trace, Unit};
use segment::{Layout, RawIndex};
use types::{DataType, FORMAT, Prop, SUPPORTED};

/// Bytes read at a time from a channel's data (a multiple of every value size).
const BLOCK: usize = 1 << 20;

/// What the first walk learns about one object.
#[derive(Debug, Clone, Copy, Default)]
struct Extent {
    values: u64,
    /// The first type seen that is not a sample type, if any.
    unsupported: Option<DataType>,
}

/// Reads the channel `opts.column` of a TDMS file.
pub(crate) fn read_tdms<R: Read + Seek>(
    mut reader: R,
    opts: &ReadOptions,
    name: Option<String>,
) -> Result<Trace, TraceError> {
    if let Some(t) = &opts.time_column {
        return Err(TraceError::UnknownColumn {
            requested: format!("time column {t}"),
            available: "a TDMS channel carries its rate in wf_increment; leave time_column unset"
                .to_string(),
        });
    }
    let file_len = reader
        .seek(SeekFrom::End(0))
        .map_err(|e| TraceError::io("input", e))?;
    let table = channel_table(&mut reader, file_len)?;
    let (objects, extents, ids, names) = (table.objects, table.extents, table.ids, table.names);
    let chosen = channels::select(&names, opts.column.as_ref(), FORMAT)?;
    let (id, channel) = (ids[chosen], names[chosen].clone());
    let extent = extents[id];
    if let Some(ty) = extent.unsupported {
        return Err(TraceError::UnsupportedData {
            format: FORMAT,
            detail: format!("channel {channel} holds {}; {SUPPORTED}", ty.name()),
        });
    }

    let obj = &objects.list[id];
    let group = objects.find(&[obj.parts[0].as_str()]);
    let root = objects.find(&[]);
    let linear = scale::scale_of(&channel, [Some(obj), group, root])?;
    let mut stated = FileMeta::default();
    match obj.prop("wf_increment") {
        Some(Prop::Num(dt)) if dt.is_finite() && *dt > 0.0 => {
            stated.set_rate(
                1.0 / dt,
                format!("wf_increment of the TDMS channel {channel}"),
            )?;
        }
        Some(Prop::Num(dt)) => {
            return Err(TraceError::InvalidValue {
                what: "wf_increment",
                value: *dt,
                place: format!("the TDMS channel {channel}"),
            });
        }
        Some(_) => {
            return Err(types::bad(format!(
                "wf_increment of channel {channel} is not a number"
            )));
        }
        None => {}
    }
    if let Some(Prop::Str(u)) = obj.prop("unit_string")
        && let Ok(unit) = u.parse::<Unit>()
    {
        stated.set_unit(unit, format!("unit_string of the TDMS channel {channel}"))?;
    }
    let resolved = meta::resolve(&stated, opts)?;
    let rate_hz = meta::require_rate(
        &resolved,
        &format!("the TDMS channel {channel} (it has no wf_increment property)"),
    )?;

    // Every value takes at least one byte of the file, so this reservation is bounded by the
    // file's size.
    let total = usize::try_from(extent.values.min(file_len))
        .map_err(|_| types::bad(format!("channel {channel} is too long")))?;
    let mut samples = Vec::with_capacity(total);
    let factor = resolved.factor_to_nm;
    // One monomorphised decoding loop per case: values used as stored need no arithmetic.
    match linear {
        None if factor == 1.0 => read_all(&mut reader, file_len, id, &mut samples, &|v| v)?,
        None => read_all(&mut reader, file_len, id, &mut samples, &|v| v * factor)?,
        Some(l) => read_all(&mut reader, file_len, id, &mut samples, &|v| {
            l.apply(v) * factor
        })?,
    }
    if let Some(i) = samples.iter().position(|v| !limits::sample_in_range(*v)) {
        return Err(limits::sample_error(samples[i], i, None));
    }
    let source = Source {
        format: Some(Format::Tdms),
        column: Some(channel.clone()),
        name,
    };
    meta::finish_trace(samples, rate_hz, &resolved, source, opts, || {
        format!("the TDMS channel {channel} has no values")
    })
}

/// The channels of a file from the first walk over its segments.
struct Table {
    objects: segment::Objects,
    extents: Vec<Extent>,
    /// Object ids of the channels with values, in file order.
    ids: Vec<usize>,
    /// Their `group/channel` names.
    names: Vec<String>,
}

fn channel_table<R: Read + Seek>(reader: &mut R, file_len: u64) -> Result<Table, TraceError> {
    let mut extents: Vec<Extent> = Vec::new();
    let objects = segment::walk(reader, file_len, |_, _, layout| {
        for &(id, ix) in layout.entries {
            if extents.len() <= id {
                extents.resize(id + 1, Extent::default());
            }
            let e = &mut extents[id];
            e.values = ix
                .count
                .checked_mul(layout.chunks)
                .and_then(|n| n.checked_add(e.values))
                .ok_or_else(|| types::bad("a channel declares more values than fit".into()))?;
            if !ix.dtype.is_sample_type() && e.unsupported.is_none() {
                e.unsupported = Some(ix.dtype);
            }
        }
        Ok(())
    })?;
    let ids: Vec<usize> = (0..objects.list.len())
        .filter(|&id| {
            objects.list[id].parts.len() == 2 && extents.get(id).is_some_and(|e| e.values > 0)
        })
        .collect();
    let names: Vec<String> = ids
        .iter()
        .map(|&id| objects.list[id].parts.join("/"))
        .collect();
    Ok(Table {
        objects,
        extents,
        ids,
        names,
    })
}

/// The `group/channel` names of the channels with numeric values (the ones [`read_tdms`]
/// reads), in file order: one walk over the segments' lead-ins and metadata.
pub(crate) fn numeric_channels<R: Read + Seek>(mut reader: R) -> Result<Vec<String>, TraceError> {
    let file_len = reader
        .seek(SeekFrom::End(0))
        .map_err(|e| TraceError::io("input", e))?;
    let table = channel_table(&mut reader, file_len)?;
    Ok(table
        .ids
        .iter()
        .zip(table.names)
        .filter(|(id, _)| table.extents[**id].unsupported.is_none())
        .map(|(_, name)| name)
        .collect())
}

/// Walks the file again, appending channel `id`'s values converted by `convert`.
fn read_all<R: Read + Seek>(
    reader: &mut R,
    file_len: u64,
    id: usize,
    samples: &mut Vec<f64>,
    convert: &impl Fn(f64) -> f64,
) -> Result<(), TraceError> {
    let mut buf = Vec::new();
    segment::walk(reader, file_len, |r, _, layout| {
        read_segment(r, layout, id, &mut buf, samples, convert)
    })?;
    Ok(())
}

/// Appends the values channel `id` has in one segment.
fn read_segment<R: Read + Seek>(
    r: &mut R,
    layout: &Layout<'_>,
    id: usize,
    buf: &mut Vec<u8>,
    out: &mut Vec<f64>,
    convert: &impl Fn(f64) -> f64,
) -> Result<(), TraceError> {
    let Some(k) = layout.entries.iter().position(|&(i, _)| i == id) else {
        return Ok(());
    };
    let ix: RawIndex = layout.entries[k].1;
    let size = ix.dtype.size().unwrap_or(1);
    if layout.interleaved {
        let offset: u64 = layout.entries[..k]
            .iter()
            .map(|(_, e)| e.dtype.size().unwrap_or(0))
            .sum();
        let stride: u64 = layout
            .entries
            .iter()
            .map(|(_, e)| e.dtype.size().unwrap_or(0))
            .sum();
        let rows_per_block = (BLOCK as u64 / stride).max(1);
        for chunk in 0..layout.chunks {
            let start = layout.data_start + chunk * layout.chunk_bytes;
            let mut row = 0;
            while row < ix.count {
                let rows = rows_per_block.min(ix.count - row);
                buf.resize((rows * stride) as usize, 0);
                segment::read_at(r, start + row * stride, buf)?;
                for line in buf.chunks_exact(stride as usize) {
                    let at = offset as usize;
                    types::decode(
                        ix.dtype,
                        &line[at..at + size as usize],
                        layout.big_endian,
                        out,
                        convert,
                    );
                }
                row += rows;
            }
        }
    } else {
        let offset: u64 = layout.entries[..k].iter().map(|(_, e)| e.bytes).sum();
        for chunk in 0..layout.chunks {
            let start = layout.data_start + chunk * layout.chunk_bytes + offset;
            let mut done = 0;
            while done < ix.bytes {
                let n = (BLOCK as u64).min(ix.bytes - done);
                buf.resize(n as usize, 0);
                segment::read_at(r, start + done, buf)?;
                types::decode(ix.dtype, buf, layout.big_endian, out, convert);
                done += n;
            }
        }
    }
    Ok(())
}
