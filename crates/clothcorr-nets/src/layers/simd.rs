//! Vectorised f32 kernels for [`super::softmax_attention`]: a row softmax with a polynomial
//! `exp` and an element-wise product, both in place.
//!
//! The code is plain loops over fixed 16-lane arrays, which LLVM vectorises; each kernel is
//! compiled three times (AVX-512F, AVX2, the baseline) and picked at run time. The arithmetic is
//! the same IEEE operations in the same order in every version (Rust never contracts to FMA and
//! the reductions run over 16 fixed lanes), so all three give the same bits.

const LANES: usize = 16;

/// `e^x` to ~2 ulp (Cephes `expf`): `e^x = 2^n e^r` with `n = round(x log₂e)` and
/// `r = x − n ln 2` (ln 2 in two parts), `e^r` by a degree-5 polynomial. Inputs are clamped to
/// [−87, 88], so `2^n` stays a normal float (`e^−87` ≈ 1.6e-38 stands in for smaller values).
#[inline(always)]
fn exp(x: f32) -> f32 {
    const LOG2_E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // 1.5 · 2²³: adding and subtracting it rounds to the nearest integer.
    const ROUND: f32 = 12_582_912.0;
    let x = x.clamp(-87.0, 88.0);
    let shifted = x * LOG2_E + ROUND;
    let n = shifted - ROUND;
    // The low mantissa bits of `shifted` hold n itself: integer ops only, no float → int
    // conversion (whose saturating semantics LLVM does not vectorise).
    let n_bits = shifted.to_bits().wrapping_sub(ROUND.to_bits());
    let r = (x - n * LN2_HI) - n * LN2_LO;
    let p = 1.987_569_1e-4;
    let p = p * r + 1.398_2e-3;
    let p = p * r + 8.333_452e-3;
    let p = p * r + 4.166_579_6e-2;
    let p = p * r + 1.666_666_5e-1;
    let p = p * r + 0.5;
    let e_r = p * (r * r) + r + 1.0;
    e_r * f32::from_bits(n_bits.wrapping_add(127) << 23)
}

#[inline(always)]
fn softmax_rows_body(data: &mut [f32], row_len: usize) {
    for row in data.chunks_exact_mut(row_len) {
        let mut lanes = [f32::NEG_INFINITY; LANES];
        let mut chunks = row.chunks_exact(LANES);
        for chunk in &mut chunks {
            for (m, &x) in lanes.iter_mut().zip(chunk) {
                *m = m.max(x);
            }
        }
        let max = chunks.remainder().iter().chain(&lanes).fold(f32::NEG_INFINITY, |a, &b| a.max(b));
        let mut sums = [0f32; LANES];
        let mut chunks = row.chunks_exact_mut(LANES);
        for chunk in &mut chunks {
            for (s, x) in sums.iter_mut().zip(chunk) {
                *x = exp(*x - max);
                *s += *x;
            }
        }
        let mut sum = 0f32;
        for x in chunks.into_remainder() {
            *x = exp(*x - max);
            sum += *x;
        }
        let inv = 1.0 / sums.iter().fold(sum, |a, &b| a + b);
        for x in row.iter_mut() {
            *x *= inv;
        }
    }
}

#[inline(always)]
fn mul_body(a: &mut [f32], b: &[f32]) {
    for (a, b) in a.iter_mut().zip(b) {
        *a *= *b;
    }
}

/// Defines `$name`, which runs `$body` compiled for the best instruction set found at run time.
macro_rules! dispatched {
    ($(#[$doc:meta])* $name:ident($($arg:ident: $ty:ty),*) => $body:ident) => {
        $(#[$doc])*
        pub(crate) fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f")]
                fn avx512($($arg: $ty),*) {
                    $body($($arg),*)
                }
                #[target_feature(enable = "avx2")]
                fn avx2($($arg: $ty),*) {
                    $body($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx512f") {
                    // SAFETY: the CPU has AVX-512F, checked just above.
                    return unsafe { avx512($($arg),*) };
                }
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: the CPU has AVX2, checked just above.
                    return unsafe { avx2($($arg),*) };
                }
            }
            $body($($arg),*)
        }
    };
}

dispatched!(
    /// Softmax of each `row_len` row of `data` (a whole number of rows), in place.
    softmax_rows_in_place(data: &mut [f32], row_len: usize) => softmax_rows_body
);

dispatched!(
    /// `a ⊙= b` (same lengths).
    mul_in_place(a: &mut [f32], b: &[f32]) => mul_body
);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_is_within_a_few_ulp_of_libm() {
        let mut worst = 0f32;
        for i in 0..=200_000 {
            let x = -87.0 + 175.0 * i as f32 / 200_000.0;
            let (ours, libm) = (exp(x), x.exp());
            worst = worst.max((ours - libm).abs() / libm);
        }
        assert!(worst < 5e-7, "max relative error {worst:e}");
        assert_eq!(exp(0.0), 1.0);
    }

    #[test]
    fn softmax_matches_the_libm_formula_and_every_version_agrees() {
        let row_len = 37; // two full 16-lane chunks and a remainder
        let data: Vec<f32> =
            (0..row_len * 3).map(|i| ((i * 7919) % 113) as f32 * 0.37 - 20.0).collect();
        let mut ours = data.clone();
        softmax_rows_in_place(&mut ours, row_len);
        let mut baseline = data.clone();
        softmax_rows_body(&mut baseline, row_len);
        assert_eq!(ours, baseline, "the dispatched and baseline kernels differ");
        for (row, out) in data.chunks(row_len).zip(ours.chunks(row_len)) {
            let max = row.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b));
            let sum: f64 = row.iter().map(|&x| ((x - max) as f64).exp()).sum();
            for (&x, &y) in row.iter().zip(out) {
                let exact = ((x - max) as f64).exp() / sum;
                assert!((y as f64 - exact).abs() <= 1e-6 * exact + 1e-12, "{y} vs {exact}");
            }
        }
    }
}
