//! The sampling rate from a time column: a one-pass uniformity check and the rate estimate.
//!
//! Rule. With times t_0..t_{n-1} (converted to seconds) the expected step is the mean step
//! h = (t_{n-1} - t_0)/(n - 1). Every step must satisfy |(t_i - t_{i-1}) - h| <= tol with
//!
//!   tol = q + 1e-6 h + 8 eps max(|t_0|, |t_{n-1}|),
//!
//! where q is the print quantum of the column (10^-d for the largest number d of decimals
//! seen, exponents counted, so `0.00001` and `1e-05` both give 1e-5): a value rounded to q is
//! off by at most q/2, a step by at most q. The 1e-6 relative term allows clock jitter well
//! below anything that matters for a drift analysis, the eps term the float rounding of the
//! times themselves. Steps must also be strictly positive. Binary columns (npy) have q = 0.
//! A limitation follows from the bound: when the step is about one print quantum (the
//! reference file's 1e-5 s steps printed with 5 decimals) a single dropped sample is within
//! rounding and cannot be told apart.
//!
//! The check needs h before it can judge a step, but h is known only at the end; instead of
//! keeping the column, the pass keeps the smallest and largest step (with their lines): all
//! steps are within tol of h exactly when these two are. O(1) memory, O(1) per value.
//!
//! The rate is 1/h, then rounded to the shortest decimal (fewest significant digits) inside
//! the interval 1/(h +- dh), dh = (s + 8 eps max|t|)/(n - 1) with s = largest minus smallest
//! step. The endpoints' rounding errors, which are all that separates h from the true step,
//! show up in the steps' spread: a 3 kHz column printed with 5 decimals has steps of 33 and
//! 34e-5 s and gives exactly 3000, the reference file's exact 1e-5 s steps give 100000
//! instead of 99999.99999999999, and a column whose steps are all equal (printed at full
//! precision, or an exact grid like 0.0, 3.0, 6.0) keeps every digit of 1/h (1/3 Hz stays
//! 0.3333333333333333). The print quantum is not used here: `3.0` may be exact or rounded to
//! one decimal, and only the steps tell.

use super::error::TraceError;

/// Relative jitter allowed on each step.
pub const STEP_REL_TOL: f64 = 1e-6;

/// A time column being checked, one value at a time.
#[derive(Debug, Clone)]
pub(crate) struct TimeAxis {
    /// The column's name for messages.
    column: String,
    /// File unit to seconds (1, 1e-3, 1e-6).
    to_seconds: f64,
    /// What a place is for messages: "line" (text) or "row" (binary).
    at: &'static str,
    n: usize,
    t0: f64,
    prev: f64,
    /// Smallest and largest step, with the place (line or row) where each ends.
    min_step: (f64, usize),
    max_step: (f64, usize),
    /// Largest decimal count seen (text input); `None` for binary input.
    max_decimals: Option<i32>,
}

/// The rate a time column gives, with its relative uncertainty.
#[derive(Debug, Clone, Copy)]
pub(crate) struct RateEstimate {
    pub rate_hz: f64,
    /// Relative tolerance within which a stated rate counts as agreeing.
    pub rel_tol: f64,
}

impl TimeAxis {
    /// A new axis for the column `column`, whose values times `to_seconds` are seconds;
    /// `at` names the places passed to [`push`](Self::push) ("line" or "row").
    pub fn new(column: String, to_seconds: f64, at: &'static str) -> Self {
        TimeAxis {
            column,
            to_seconds,
            at,
            n: 0,
            t0: 0.0,
            prev: 0.0,
            min_step: (f64::INFINITY, 0),
            max_step: (f64::NEG_INFINITY, 0),
            max_decimals: None,
        }
    }

    /// The column's name.
    pub fn column(&self) -> &str {
        &self.column
    }

    /// Adds the next time value. `decimals` is its printed decimal count (text input only),
    /// `place` the 1-based line (text) or 0-based row (binary) for messages.
    pub fn push(
        &mut self,
        raw: f64,
        decimals: Option<i32>,
        place: usize,
        line: Option<usize>,
    ) -> Result<(), TraceError> {
        let t = raw * self.to_seconds;
        if !t.is_finite() {
            return Err(TraceError::NonFinite {
                what: "time value",
                index: self.n,
                line,
            });
        }
        if let Some(d) = decimals {
            self.max_decimals = Some(self.max_decimals.map_or(d, |m| m.max(d)));
        }
        if self.n == 0 {
            self.t0 = t;
        } else {
            let step = t - self.prev;
            if step <= 0.0 {
                let expected = if self.n >= 2 {
                    (self.prev - self.t0) / (self.n - 1) as f64
                } else {
                    f64::NAN
                };
                return Err(TraceError::NonUniformTime {
                    column: self.column.clone(),
                    at: self.at,
                    line: place,
                    step_s: step,
                    expected_s: expected,
                    tolerance_s: 0.0,
                });
            }
            if step < self.min_step.0 {
                self.min_step = (step, place);
            }
            if step > self.max_step.0 {
                self.max_step = (step, place);
            }
        }
        self.prev = t;
        self.n += 1;
        Ok(())
    }

    /// Checks uniformity and estimates the rate; `None` with fewer than two values.
    pub fn finish(&self) -> Result<Option<RateEstimate>, TraceError> {
        if self.n < 2 {
            return Ok(None);
        }
        let span = self.prev - self.t0;
        let steps = (self.n - 1) as f64;
        let h = span / steps;
        let q = self
            .max_decimals
            .map_or(0.0, |d| 10f64.powi(-d) * self.to_seconds);
        let float_err = 8.0 * f64::EPSILON * self.t0.abs().max(self.prev.abs());
        let tol = q + STEP_REL_TOL * h + float_err;
        let over = self.max_step.0 - h;
        let under = h - self.min_step.0;
        if over > tol || under > tol {
            let (step, place) = if over >= under {
                self.max_step
            } else {
                self.min_step
            };
            return Err(TraceError::NonUniformTime {
                column: self.column.clone(),
                at: self.at,
                line: place,
                step_s: step,
                expected_s: h,
                tolerance_s: tol,
            });
        }
        let spread = self.max_step.0 - self.min_step.0;
        let dh = (spread + float_err) / steps;
        let rate = 1.0 / h;
        let lo = 1.0 / (h + dh);
        let hi = if h > dh {
            1.0 / (h - dh)
        } else {
            f64::INFINITY
        };
        Ok(Some(RateEstimate {
            rate_hz: shortest_within(rate, lo, hi),
            rel_tol: dh / h + STEP_REL_TOL,
        }))
    }
}

/// The number with the fewest significant digits in [lo, hi], starting from `x` (in it).
fn shortest_within(x: f64, lo: f64, hi: f64) -> f64 {
    for digits in 1..=17usize {
        let text = format!("{:.*e}", digits - 1, x);
        if let Ok(r) = text.parse::<f64>()
            && r >= lo
            && r <= hi
        {
            return r;
        }
    }
    x
}

/// The printed decimal count of a number's text: digits after the point minus the exponent
/// (`0.00001` -> 5, `1e-05` -> 5, `2.50e3` -> -1). One pass, no allocation: it runs on every
/// time cell.
pub(crate) fn decimals(text: &[u8]) -> i32 {
    let mut frac = 0i32;
    let mut in_frac = false;
    for (i, &b) in text.iter().enumerate() {
        match b {
            b'.' => in_frac = true,
            b'0'..=b'9' if in_frac => frac += 1,
            b'e' | b'E' => return frac.saturating_sub(exponent(&text[i + 1..])),
            _ => {}
        }
    }
    frac
}

/// The value of an exponent's text (`-05`, `+3`, `12`), saturating; 0 if malformed.
fn exponent(text: &[u8]) -> i32 {
    let (negative, digits) = match text.first() {
        Some(b'-') => (true, &text[1..]),
        Some(b'+') => (false, &text[1..]),
        _ => (false, text),
    };
    let mut value = 0i32;
    for &b in digits {
        if !b.is_ascii_digit() {
            return 0;
        }
        value = value.saturating_mul(10).saturating_add((b - b'0') as i32);
    }
    if negative { -value } else { value }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decimal_counts() {
        assert_eq!(decimals(b"0.00001"), 5);
        assert_eq!(decimals(b"1e-05"), 5);
        assert_eq!(decimals(b"3.0000000000000004e-05"), 21);
        assert_eq!(decimals(b"12"), 0);
        assert_eq!(decimals(b"2.50e3"), -1);
        assert_eq!(decimals(b"-1.5E+2"), -1);
        assert_eq!(decimals(b"7."), 0);
    }

    #[test]
    fn snapping_keeps_precision_it_has() {
        assert_eq!(
            shortest_within(99999.99999999999, 99999.9, 100000.1),
            100000.0
        );
        let x = 1.0 / 3.0;
        assert_eq!(shortest_within(x, x, x), x);
    }

    #[test]
    fn printed_grid_at_3khz_is_uniform() {
        // 3 kHz printed with 5 decimals: steps alternate 33/34 quanta around 33.33.
        let mut axis = TimeAxis::new("t".into(), 1.0, "line");
        for i in 0..3000 {
            let text = format!("{:.5}", i as f64 / 3000.0);
            let v: f64 = text.parse().unwrap();
            axis.push(v, Some(decimals(text.as_bytes())), i + 1, Some(i + 1))
                .unwrap();
        }
        let est = axis.finish().unwrap().unwrap();
        assert_eq!(est.rate_hz, 3000.0);
    }

    #[test]
    fn a_gap_is_found() {
        let mut axis = TimeAxis::new("t".into(), 1.0, "line");
        let mut line = 0;
        for i in (0..100).filter(|&i| i != 40) {
            line += 1;
            let t = i as f64 * 1e-3;
            axis.push(t, None, line, Some(line)).unwrap();
        }
        match axis.finish() {
            // Values 0..=39 are on lines 1..=40; the step to 0.041 ends on line 41.
            Err(TraceError::NonUniformTime { line, .. }) => assert_eq!(line, 41),
            other => panic!("expected a non-uniform error, got {other:?}"),
        }
    }
}
