//! Whole numbers written with a fraction or an exponent (`2056.0`, `1e3`), which JSON
//! Schema counts as `integer`s, read as integers: serde takes only a number written as an
//! integer for an integer field, so without this a client that follows the schema would be
//! refused. A number with a non-zero fraction stays as it is, for serde to refuse.

use serde_json::{Number, Value};

/// The integer form of `n` when it is a float with no fraction within `i64` (negative) or
/// `u64` (otherwise) range; `None` for integers, fractions and floats out of both ranges.
pub(crate) fn as_integer(n: &Number) -> Option<Number> {
    if !n.is_f64() {
        return None;
    }
    // Every f64 at or beyond 2^53 in magnitude is a whole number; the casts below are exact
    // within the ranges checked.
    let f = n.as_f64()?;
    if f.fract() != 0.0 {
        None
    } else if (0.0..18_446_744_073_709_551_616.0).contains(&f) {
        Some(Number::from(f as u64))
    } else if (-9_223_372_036_854_775_808.0..0.0).contains(&f) {
        Some(Number::from(f as i64))
    } else {
        None
    }
}

/// Rewrites every whole number written as a float, anywhere in `v`, as that integer.
/// Floating-point fields take the integer form unchanged.
pub(crate) fn rewrite_as_integers(v: &mut Value) {
    match v {
        Value::Number(n) => {
            if let Some(i) = as_integer(n) {
                *n = i;
            }
        }
        Value::Array(items) => items.iter_mut().for_each(rewrite_as_integers),
        Value::Object(fields) => fields.values_mut().for_each(rewrite_as_integers),
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_whole_floats_become_integers() {
        let n = |v: Value| match v {
            Value::Number(n) => n,
            _ => unreachable!("a number literal"),
        };
        let cases = [
            (serde_json::json!(2056.0), Some(serde_json::json!(2056))),
            (serde_json::json!(1e3), Some(serde_json::json!(1000))),
            (serde_json::json!(-3.0), Some(serde_json::json!(-3))),
            (serde_json::json!(0.5), None),
            (serde_json::json!(1e30), None),
            (serde_json::json!(7), None),
        ];
        for (given, want) in cases {
            let got = as_integer(&n(given.clone())).map(Value::Number);
            assert_eq!(got, want, "{given}");
        }
    }
}
