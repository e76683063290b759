//! Deterministic mutations of a file's bytes: execution `index` of a run with `seed` always
//! makes the same input.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Integers that break size and offset arithmetic, little-endian when written.
const INTERESTING_U64: [u64; 12] = [
    0,
    1,
    u64::MAX,
    0x7fff_ffff,
    0x8000_0000,
    0xffff_ffff,
    0xffff,
    0x1_0000,
    1 << 40,
    1_000_000_000_000,
    i64::MAX as u64,
    255,
];

/// f32 bit patterns readers must refuse or survive.
const INTERESTING_F32: [f32; 6] = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 1e30, -1e30, 0.0];

/// Replacements for a run of digits in text (a declared shape, a JSON count or size).
const HUGE_NUMBERS: [&str; 8] = [
    "99999999999999999999",
    "1000000000000",
    "4294967296",
    "0",
    "-1",
    "1e308",
    "NaN",
    "2147483648",
];

/// numpy dtypes to swap in for `<f4`: wrong width, wrong kind, pickled objects, other order.
const DTYPES: [&str; 6] = ["<f8", "<i4", "|O8", ">f4", "<f2", "|b1"];

/// The rng of execution `index` of the run with `seed`.
pub fn exec_rng(seed: u64, index: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(index);
    rng
}

/// The input of execution `index`: which corpus file (of `files`) and its mutated bytes.
pub fn mutated(seed: u64, index: u64, files: &[Vec<u8>]) -> (usize, Vec<u8>) {
    let mut rng = exec_rng(seed, index);
    let which = rng.random_range(0..files.len().max(1));
    let mut bytes = files.get(which).cloned().unwrap_or_default();
    let rounds = rng.random_range(1..=4);
    for _ in 0..rounds {
        mutate_once(&mut rng, &mut bytes);
    }
    (which, bytes)
}

fn mutate_once(rng: &mut impl Rng, b: &mut Vec<u8>) {
    let len = b.len();
    match rng.random_range(0..13) {
        0 => {
            for _ in 0..rng.random_range(1..=8) {
                if len > 0 {
                    let k = at(rng, len);
                    b[k] ^= 1 << rng.random_range(0..8);
                }
            }
        }
        1 if len > 0 => {
            let k = at(rng, len);
            b[k] = [0u8, 1, 0x7f, 0x80, 0xff][rng.random_range(0..5)];
        }
        2 | 3 => {
            // An interesting integer of 2, 4 or 8 bytes; a third of the time in the zip
            // directory at the end, where entry counts, sizes and offsets live.
            let v = INTERESTING_U64[rng.random_range(0..INTERESTING_U64.len())];
            let width = [2usize, 4, 8][rng.random_range(0..3)];
            let span = len.saturating_sub(width);
            let k = if rng.random_bool(0.33) && span > 0 {
                span - at(rng, span.min(120))
            } else {
                at(rng, span + 1)
            };
            let bytes = v.to_le_bytes();
            for (j, byte) in bytes.iter().take(width).enumerate() {
                if let Some(slot) = b.get_mut(k + j) {
                    *slot = *byte;
                }
            }
        }
        4 if len >= 4 => {
            let k = at(rng, len / 4) * 4;
            let v = INTERESTING_F32[rng.random_range(0..INTERESTING_F32.len())];
            b[k..k + 4].copy_from_slice(&v.to_le_bytes());
        }
        5 => b.truncate(at(rng, len + 1)),
        6 if len > 0 => {
            let start = at(rng, len);
            let end = (start + rng.random_range(1..=64)).min(len);
            b.drain(start..end);
        }
        7 => {
            let k = at(rng, len + 1);
            let n = rng.random_range(1..=32);
            let junk: Vec<u8> = (0..n).map(|_| rng.random()).collect();
            b.splice(k..k, junk);
        }
        8 if len > 0 => {
            // Duplicate a chunk (duplicate keys in JSON and TOML, repeated zip entries).
            let start = at(rng, len);
            let end = (start + rng.random_range(1..=256)).min(len);
            let chunk = b[start..end].to_vec();
            let k = at(rng, len + 1);
            b.splice(k..k, chunk);
        }
        9 => replace_digits(rng, b),
        10 => swap_dtype(rng, b),
        11 if len > 1 => {
            // Copy one range over another.
            let n = rng.random_range(1..=64).min(len);
            let from = at(rng, len - n + 1);
            let to = at(rng, len - n + 1);
            let chunk = b[from..from + n].to_vec();
            b[to..to + n].copy_from_slice(&chunk);
        }
        _ => {
            if len > 0 {
                let k = at(rng, len);
                b[k] = rng.random();
            }
        }
    }
}

/// Replaces a run of ASCII digits (found from a random start) with a huge or odd number.
/// A uniform index below `n` (0 when `n` is 0).
fn at(rng: &mut impl Rng, n: usize) -> usize {
    if n == 0 { 0 } else { rng.random_range(0..n) }
}

fn replace_digits(rng: &mut impl Rng, b: &mut Vec<u8>) {
    if b.is_empty() {
        return;
    }
    let from = rng.random_range(0..b.len());
    let Some(start) = (from..b.len()).chain(0..from).find(|&k| b[k].is_ascii_digit()) else {
        return;
    };
    let end = (start..b.len()).find(|&k| !b[k].is_ascii_digit()).unwrap_or(b.len());
    let with = HUGE_NUMBERS[rng.random_range(0..HUGE_NUMBERS.len())];
    b.splice(start..end, with.bytes());
}

/// Swaps one `<f4` / `<i4` / `<i8` dtype of an .npy header for another.
fn swap_dtype(rng: &mut impl Rng, b: &mut [u8]) {
    let patterns: [&[u8]; 4] = [b"<f4", b"<i4", b"<i8", b"|b1"];
    let hits: Vec<usize> = (0..b.len().saturating_sub(2))
        .filter(|&k| patterns.iter().any(|p| &b[k..k + 3] == *p))
        .collect();
    if hits.is_empty() {
        return;
    }
    let k = hits[rng.random_range(0..hits.len())];
    b[k..k + 3].copy_from_slice(DTYPES[rng.random_range(0..DTYPES.len())].as_bytes());
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_execution_index_always_makes_the_same_input() {
        let files = vec![b"{\"rows\": 48, \"shape\": (2304, 3)}".to_vec(), vec![7u8; 300]];
        for index in 0..200 {
            assert_eq!(mutated(3, index, &files), mutated(3, index, &files));
        }
        let distinct: std::collections::HashSet<_> =
            (0..200).map(|i| mutated(3, i, &files)).collect();
        assert!(distinct.len() > 150, "{} distinct inputs of 200", distinct.len());
        assert_ne!(mutated(3, 5, &files), mutated(4, 5, &files));
        // Empty files are mutated without panicking too.
        for index in 0..100 {
            mutated(1, index, &[Vec::new()]);
        }
    }
}
