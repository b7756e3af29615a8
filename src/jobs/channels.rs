//! Which channels of a stored trace a job analyses, and the one it subtracts from them.
//!
//! Rule: `options.channels`, each resolved like a TDMS or HDF5 channel
//! ([`crate::trace::select_channel`]: the full name, the bare name where unique, either
//! case-insensitively where unique, or a 0-based index), in the order given, without
//! repeats; absent, every position channel ([`crate::trace::is_position_channel`]: not a
//! sum, total, force, time or trigger channel; an unnamed channel counts as one) other than
//! the reference, in the trace's order, and when there is none, channel 0. So a
//! single-channel trace is analysed as it always was. `options.reference_channel`, resolved
//! the same way, is subtracted sample by sample from every analysed channel.
//!
//! Contract: an unknown or ambiguous name, an empty list, a repeat, or more than
//! [`MAX_CHANNELS`](crate::trace::MAX_CHANNELS) channels are an error whose message lists
//! the trace's channels. O(channels x names) time.

use crate::analysis::pipeline::Options;
use crate::store::TraceRecord;
use crate::trace::{MAX_CHANNELS, is_position_channel, select_channel};

/// The channels a job analyses, as positions in `TraceRecord::channels`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelPlan {
    /// The analysed channels, the report's top level first.
    pub analysed: Vec<usize>,
    /// The channel subtracted from each, if any.
    pub reference: Option<usize>,
}

/// The plan for `options` on `trace` (see the module doc); the error is a message for the
/// client.
pub fn plan(trace: &TraceRecord, options: &Options) -> Result<ChannelPlan, String> {
    let names = trace.channel_names();
    let resolve = |wanted: &str, what: &str| {
        select_channel(&names, wanted).map_err(|e| format!("options.{what}: {e}"))
    };
    let reference = match options.reference_channel.as_deref() {
        Some(r) => Some(resolve(r, "reference_channel")?),
        None => None,
    };
    let analysed = match &options.channels {
        Some(list) => {
            if list.is_empty() || list.len() > MAX_CHANNELS {
                return Err(format!(
                    "options.channels: give 1 to {MAX_CHANNELS} channels of the trace's {}: {}",
                    names.len(),
                    names.join(", ")
                ));
            }
            let mut chosen = Vec::with_capacity(list.len());
            for wanted in list {
                let i = resolve(wanted, "channels")?;
                if chosen.contains(&i) {
                    return Err(format!(
                        "options.channels: {:?} names channel {} a second time",
                        wanted, names[i]
                    ));
                }
                chosen.push(i);
            }
            chosen
        }
        None => {
            let positions: Vec<usize> = (0..names.len())
                .filter(|&i| Some(i) != reference)
                .filter(|&i| trace.channels[i].name.is_none() || is_position_channel(&names[i]))
                .collect();
            if positions.is_empty() {
                vec![0]
            } else {
                positions
            }
        }
    };
    Ok(ChannelPlan {
        analysed,
        reference,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::ChannelRecord;

    fn trace(names: &[&str]) -> TraceRecord {
        let channels = names
            .iter()
            .enumerate()
            .map(|(i, n)| ChannelRecord {
                idx: i as u32,
                name: Some(n.to_string()),
                unit: "nm".into(),
                scale_nm_per_v: None,
                samples: 10,
                bytes: 80,
                checksum_sha256: String::new(),
            })
            .collect();
        TraceRecord {
            id: uuid::Uuid::nil(),
            name: None,
            format: "tdms".into(),
            column: Some(names[0].to_string()),
            unit: "nm".into(),
            scale_nm_per_v: None,
            rate_hz: 1.0,
            samples: 10,
            bytes: 80,
            checksum_sha256: String::new(),
            created_ms: 0,
            channels,
        }
    }

    fn with(channels: Option<&[&str]>, reference: Option<&str>) -> Options {
        Options {
            channels: channels.map(|c| c.iter().map(|s| s.to_string()).collect()),
            reference_channel: reference.map(str::to_string),
            ..Options::default()
        }
    }

    #[test]
    fn default_is_every_position_channel_but_the_reference() {
        let t = trace(&["QPD/x", "QPD/y", "QPD/sum", "Reference/x"]);
        assert_eq!(plan(&t, &with(None, None)).unwrap().analysed, [0, 1, 3]);
        let p = plan(&t, &with(None, Some("Reference/x"))).unwrap();
        assert_eq!((p.analysed, p.reference), (vec![0, 1], Some(3)));
        assert_eq!(
            plan(&trace(&["sum"]), &with(None, None)).unwrap().analysed,
            [0]
        );
    }

    #[test]
    fn named_channels_resolve_like_the_selector() {
        let t = trace(&["QPD/x", "QPD/y", "QPD/sum", "Reference/x"]);
        let p = plan(&t, &with(Some(&["y", "QPD/x", "3"]), None)).unwrap();
        assert_eq!(p.analysed, [1, 0, 3]);
        let e = plan(&t, &with(Some(&["z"]), None)).unwrap_err();
        assert!(e.contains("QPD/x, QPD/y, QPD/sum, Reference/x"), "{e}");
        let e = plan(&t, &with(Some(&["x"]), None)).unwrap_err();
        assert!(e.contains("several groups"), "{e}");
        assert!(plan(&t, &with(Some(&["y", "QPD/y"]), None)).is_err());
        assert!(plan(&t, &with(Some(&[]), None)).is_err());
        assert!(plan(&t, &with(None, Some("nope"))).is_err());
    }
}
