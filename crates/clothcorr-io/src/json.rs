//! Numbers written to JSON files that are read back and written again (checkpoint states).

/// `x`, or where serde_json would not read `x` back to the same bits (its default float parser
/// is not correctly rounded for some 17-digit numbers), the nearest value of fewer significant
/// digits that it does. A resume writes a checkpoint's rows again; without this a value could
/// change in its last bit each time (found by `scripts/reliability/kill_jobs.py`). The
/// `float_roundtrip` feature would fix the parser, at the price of rebuilding every crate that
/// uses serde_json.
pub fn json_stable(x: f64) -> f64 {
    let reads_back = |v: f64| {
        serde_json::to_string(&v).ok().and_then(|t| serde_json::from_str::<f64>(&t).ok()) == Some(v)
    };
    if !x.is_finite() || reads_back(x) {
        return x;
    }
    (1..=16)
        .rev()
        .filter_map(|digits| format!("{x:.*e}", digits - 1).parse::<f64>().ok())
        .find(|&v| reads_back(v))
        .unwrap_or(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A resumed run's seconds (1.4506082 + 0.3 = 1.7506082000000001) read back 1 ulp off
    /// without it, so each resume rewrote the rows of its checkpoint.
    #[test]
    fn values_read_back_to_their_bits() {
        let mut x = 1.4506082f64;
        for k in 0..2000 {
            x += 0.3 + k as f64 * 1e-7;
            let v = json_stable(x);
            assert!((v - x).abs() <= 1e-12 * x);
            let back: f64 = serde_json::from_str(&serde_json::to_string(&v).unwrap()).unwrap();
            assert_eq!(back.to_bits(), v.to_bits(), "{x}");
        }
    }
}
