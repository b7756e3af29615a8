//! Choosing one channel of a file whose channels sit in groups (TDMS, HDF5).
//!
//! A channel is named `group/channel` (`QPD/x`, `Force HF/Force 1x`). The selector
//! ([`ColumnSelector`]) matches, in order: the full name exactly; the bare channel name when
//! exactly one group has it; the full name, then the bare name, case-insensitively when that
//! is unique; or a 0-based index in file order. No selector picks the only channel of a
//! one-channel file. A bare name held by several groups, or no selector with several
//! channels, is an ambiguity error listing the candidates; a name matching nothing is an
//! unknown-column error listing the channels present (cut to the message budget of
//! [`limits`](super::limits)). O(channels x name length) time, no allocation beyond the
//! error message.

use super::error::TraceError;
use super::limits::{join_bounded, shorten};
use super::options::ColumnSelector;

/// Index of the channel `sel` names in `names` (full `group/channel` names, in file order).
/// `format` ("TDMS", "HDF5") words the messages.
pub(crate) fn select(
    names: &[String],
    sel: Option<&ColumnSelector>,
    format: &str,
) -> Result<usize, TraceError> {
    let listing = || join_bounded(names.iter().map(String::as_str));
    let Some(sel) = sel else {
        return match names.len() {
            0 => Err(TraceError::Empty {
                detail: format!("the {format} file has no channel with numeric data"),
            }),
            1 => Ok(0),
            n => Err(TraceError::AmbiguousColumn {
                count: n,
                candidates: listing(),
            }),
        };
    };
    let name = match sel {
        ColumnSelector::Index(i) if *i < names.len() => return Ok(*i),
        ColumnSelector::Index(i) => {
            return Err(TraceError::UnknownColumn {
                requested: format!("index {i}"),
                available: format!(
                    "the {format} file has {} channels: {}",
                    names.len(),
                    listing()
                ),
            });
        }
        ColumnSelector::Name(n) => n.trim(),
    };
    if let Some(i) = names.iter().position(|n| n == name) {
        return Ok(i);
    }
    let bare = |full: &str| full.rsplit_once('/').map_or(full, |(_, c)| c).to_string();
    let pass = |matches: &dyn Fn(&str) -> bool| -> Option<Result<usize, TraceError>> {
        let hits: Vec<usize> = (0..names.len()).filter(|&i| matches(&names[i])).collect();
        match hits.len() {
            0 => None,
            1 => Some(Ok(hits[0])),
            n => Some(Err(TraceError::AmbiguousColumn {
                count: n,
                candidates: format!(
                    "{:?} is a channel of several groups: {}",
                    shorten(name),
                    join_bounded(hits.iter().map(|&i| names[i].as_str()))
                ),
            })),
        }
    };
    let lower = name.to_lowercase();
    let found = pass(&|n| bare(n) == name)
        .or_else(|| pass(&|n| n.to_lowercase() == lower))
        .or_else(|| pass(&|n| bare(n).to_lowercase() == lower));
    match found {
        Some(r) => r,
        None => Err(TraceError::UnknownColumn {
            requested: format!("{:?}", shorten(name)),
            available: format!("the {format} file has the channels {}", listing()),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names() -> Vec<String> {
        ["QPD/x", "QPD/y", "QPD/sum", "Reference/x"]
            .map(String::from)
            .to_vec()
    }

    fn name(s: &str) -> ColumnSelector {
        ColumnSelector::Name(s.into())
    }

    #[test]
    fn full_bare_case_and_index() {
        let n = names();
        assert_eq!(select(&n, Some(&name("Reference/x")), "TDMS").unwrap(), 3);
        assert_eq!(select(&n, Some(&name("sum")), "TDMS").unwrap(), 2);
        assert_eq!(select(&n, Some(&name("qpd/Y")), "TDMS").unwrap(), 1);
        assert_eq!(
            select(&n, Some(&ColumnSelector::Index(1)), "TDMS").unwrap(),
            1
        );
    }

    #[test]
    fn ambiguous_and_unknown_names_list_the_channels() {
        let n = names();
        let e = select(&n, Some(&name("x")), "TDMS").unwrap_err();
        assert_eq!(e.kind(), "ambiguous-column");
        assert!(e.to_string().contains("QPD/x, Reference/x"), "{e}");
        let e = select(&n, Some(&name("z")), "TDMS").unwrap_err();
        assert_eq!(e.kind(), "unknown-column");
        assert!(
            e.to_string().contains("QPD/x, QPD/y, QPD/sum, Reference/x"),
            "{e}"
        );
        assert_eq!(
            select(&n, None, "TDMS").unwrap_err().kind(),
            "ambiguous-column"
        );
        assert_eq!(select(&n[..1], None, "TDMS").unwrap(), 0);
    }
}
