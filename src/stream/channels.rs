//! Interleaved channels (`"channels": N` in `start`): one [`Corrector`] per channel, frames
//! of sample groups `x0 y0 x1 y1 ..` in and out.
//!
//! Contract: a frame must hold a whole number of groups ([`check_groups`]); channel c's
//! samples are the frame's samples c, c + N, c + 2N, .., filtered by channel c's corrector
//! with its own state, and written back to the same positions of the reply. So each channel's
//! output is exactly what a one-channel stream of its samples alone would give, whatever the
//! frame sizes. With one channel the frame goes to the corrector as it is.
//!
//! Cost per frame of n samples: the correctors' work plus two copies of the frame; memory:
//! the correctors and two frame-sized scratch buffers per channel set (reused).

use super::StreamError;
use super::corrector::Corrector;
use super::protocol::MAX_CHANNELS;

/// Checks that `samples` is a whole number of `channels`-sample groups.
pub fn check_groups(samples: usize, channels: usize) -> Result<(), StreamError> {
    if channels > 1 && !samples.is_multiple_of(channels) {
        return Err(StreamError::RaggedGroups { samples, channels });
    }
    Ok(())
}

/// Channel `c` of interleaved samples.
pub fn channel(interleaved: &[f64], channels: usize, c: usize) -> impl Iterator<Item = f64> + '_ {
    interleaved.iter().skip(c).step_by(channels.max(1)).copied()
}

/// The correctors of a stream, one per channel.
#[derive(Debug, Clone)]
pub struct ChannelSet {
    correctors: Vec<Corrector>,
    split_in: Vec<f64>,
    split_out: Vec<f64>,
}

impl ChannelSet {
    /// One corrector per channel, 1..=[`MAX_CHANNELS`] of them.
    pub fn new(correctors: Vec<Corrector>) -> Result<ChannelSet, StreamError> {
        if !(1..=MAX_CHANNELS).contains(&correctors.len()) {
            return Err(StreamError::invalid(
                "channels",
                format!("got {}, allowed 1..={MAX_CHANNELS}", correctors.len()),
            ));
        }
        Ok(ChannelSet {
            correctors,
            split_in: Vec::new(),
            split_out: Vec::new(),
        })
    }

    /// Number of channels.
    pub fn channels(&self) -> usize {
        self.correctors.len()
    }

    /// The correctors, in channel order.
    pub fn correctors(&self) -> &[Corrector] {
        &self.correctors
    }

    /// Compensates one interleaved frame (nm) into `out` (resized to it, capacity reused).
    pub fn process_into(&mut self, input: &[f64], out: &mut Vec<f64>) -> Result<(), StreamError> {
        let n = self.correctors.len();
        if n == 1 {
            return self.correctors[0].process_into(input, out);
        }
        check_groups(input.len(), n)?;
        out.clear();
        out.resize(input.len(), 0.0);
        for (c, corrector) in self.correctors.iter_mut().enumerate() {
            self.split_in.clear();
            self.split_in.extend(channel(input, n, c));
            corrector.process_into(&self.split_in, &mut self.split_out)?;
            for (slot, &v) in out.iter_mut().skip(c).step_by(n).zip(&self.split_out) {
                *slot = v;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn groups_must_be_whole() {
        assert!(check_groups(6, 3).is_ok());
        assert!(check_groups(7, 1).is_ok());
        assert_eq!(
            check_groups(7, 2),
            Err(StreamError::RaggedGroups {
                samples: 7,
                channels: 2
            })
        );
        let x = [0.0, 10.0, 1.0, 11.0, 2.0, 12.0];
        assert_eq!(
            channel(&x, 2, 1).collect::<Vec<_>>(),
            vec![10.0, 11.0, 12.0]
        );
    }
}
