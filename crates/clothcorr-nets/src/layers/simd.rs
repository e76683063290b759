//! Vectorised f32 kernels of [`super::softmax_attention`]: one head's forward and backward, a
//! query row at a time, with a row softmax on a polynomial `exp`.
//!
//! Per query row `i` the scores `s = q_i Kᵀ` (`M` values, in L1) are built as `d_k` AXPYs over
//! the rows of the transposed `Kᵀ` `[d_k, M]`, softmax'ed in place and mixed into `o_i = Σ_j p_j v_j`
//! with a `d_v`-wide accumulator (one AVX-512 register at `d_v` = 16): no `N × M` matrix, no
//! packing, each `K`, `V` row read from L2. The backward does the same per row (see
//! [`attention_backward`]).
//!
//! The code is plain loops over fixed-size arrays, which LLVM vectorises; each kernel is
//! compiled three times (`clothcorr_io::dispatched!`: AVX-512, AVX2 + FMA, the baseline) and
//! picked at run time. The arithmetic is the same IEEE operations in the same order in every
//! version: products are accumulated by `mul_add`, which is one correctly rounded fused
//! operation everywhere (an FMA instruction, or libm's `fmaf` on the baseline, slow but exact),
//! and the reductions run over a fixed number of lanes; so all three give the same bits.

/// Independent lanes of the softmax reductions: four AVX-512 registers, so that the additions
/// of the row sum do not wait on each other.
const LANES: usize = 64;

/// Query rows per block: four rows share each read of `Kᵀ` (and `Vᵀ`) for their scores, and in
/// the backward each read and write of the `dKᵀ`, `dVᵀ` accumulators.
pub(crate) const BLOCK_ROWS: usize = 4;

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
    let p: f32 = 1.987_569_1e-4;
    let p = p.mul_add(r, 1.398_2e-3);
    let p = p.mul_add(r, 8.333_452e-3);
    let p = p.mul_add(r, 4.166_579_6e-2);
    let p = p.mul_add(r, 1.666_666_5e-1);
    let p = p.mul_add(r, 0.5);
    let e_r = p.mul_add(r * r, r) + 1.0;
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

/// `acc + a·x + b·y + c·z + d·w` as four fused multiply-adds (each rounded once).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn fma4(a: f32, x: f32, b: f32, y: f32, c: f32, z: f32, d: f32, w: f32, acc: f32) -> f32 {
    d.mul_add(w, c.mul_add(z, b.mul_add(y, a.mul_add(x, acc))))
}

/// `s = Σ_c x_c t_c` for the rows `t_c` (each `s.len()` long) of `t` `[x.len(), s.len()]`: the
/// scores of one query against all keys from the transposed keys. Four rows per pass over `s`.
#[inline(always)]
fn scores_row(x: &[f32], t: &[f32], s: &mut [f32]) {
    let m = s.len();
    s.fill(0.0);
    let mut rows = t.chunks_exact(m);
    let mut xs = x.chunks_exact(4);
    for x4 in &mut xs {
        let (t0, t1, t2, t3) = (rows.next(), rows.next(), rows.next(), rows.next());
        let (Some(t0), Some(t1), Some(t2), Some(t3)) = (t0, t1, t2, t3) else { return };
        for ((((s, &a), &b), &c), &d) in s.iter_mut().zip(t0).zip(t1).zip(t2).zip(t3) {
            *s = fma4(x4[0], a, x4[1], b, x4[2], c, x4[3], d, *s);
        }
    }
    for (&xc, tc) in xs.remainder().iter().zip(rows) {
        for (s, &t) in s.iter_mut().zip(tc) {
            *s = xc.mul_add(t, *s);
        }
    }
}

/// [`scores_row`] for four queries `x` `[4, d]` at once into `s` `[4, m]`: each row of `t` is
/// read once for the four. The same sums in the same order as [`scores_row`], so the same bits.
#[inline(always)]
fn scores_rows4(x: &[f32], t: &[f32], s: &mut [f32]) {
    let (d, m) = (x.len() / 4, s.len() / 4);
    if d < 4 {
        s.fill(0.0);
    }
    let (s0, rest) = s.split_at_mut(m);
    let (s1, rest) = rest.split_at_mut(m);
    let (s2, s3) = rest.split_at_mut(m);
    let x_at = |c: usize| [x[c], x[d + c], x[2 * d + c], x[3 * d + c]];
    let mut c = 0;
    while c + 4 <= d {
        let quad = [x_at(c), x_at(c + 1), x_at(c + 2), x_at(c + 3)];
        let rows = [0, 1, 2, 3].map(|i| &t[(c + i) * m..(c + i + 1) * m]);
        // The first pass starts from zero instead of reading a zeroed row: the same sums
        // (`mul_add(x, y, 0)` either way).
        if c == 0 {
            scores_quad::<true>(quad, rows, [&mut *s0, &mut *s1, &mut *s2, &mut *s3]);
        } else {
            scores_quad::<false>(quad, rows, [&mut *s0, &mut *s1, &mut *s2, &mut *s3]);
        }
        c += 4;
    }
    for c in c..d {
        let a = x_at(c);
        let outputs = s0.iter_mut().zip(s1.iter_mut()).zip(s2.iter_mut()).zip(s3.iter_mut());
        for (t, (((s0, s1), s2), s3)) in t[c * m..(c + 1) * m].iter().zip(outputs) {
            *s0 = a[0].mul_add(*t, *s0);
            *s1 = a[1].mul_add(*t, *s1);
            *s2 = a[2].mul_add(*t, *s2);
            *s3 = a[3].mul_add(*t, *s3);
        }
    }
}

/// Four key dimensions `rows` (of `Kᵀ`) of four queries' scores: `s_r += Σ_k quad[k][r] rows[k]`,
/// from zero when `FIRST`.
#[inline(always)]
fn scores_quad<const FIRST: bool>(quad: [[f32; 4]; 4], rows: [&[f32]; 4], s: [&mut [f32]; 4]) {
    let [a, b, e, f] = quad;
    let [s0, s1, s2, s3] = s;
    let columns = rows[0].iter().zip(rows[1]).zip(rows[2]).zip(rows[3]);
    let outputs = s0.iter_mut().zip(s1.iter_mut()).zip(s2.iter_mut()).zip(s3.iter_mut());
    let start = |s: &f32| if FIRST { 0.0 } else { *s };
    for ((((&t0, &t1), &t2), &t3), (((s0, s1), s2), s3)) in columns.zip(outputs) {
        *s0 = fma4(a[0], t0, b[0], t1, e[0], t2, f[0], t3, start(s0));
        *s1 = fma4(a[1], t0, b[1], t1, e[1], t2, f[1], t3, start(s1));
        *s2 = fma4(a[2], t0, b[2], t1, e[2], t2, f[2], t3, start(s2));
        *s3 = fma4(a[3], t0, b[3], t1, e[3], t2, f[3], t3, start(s3));
    }
}

/// Scores of the `rows` (1 to 4) queries of `x` `[rows, d]` into `s` `[4, m]`'s first rows.
#[inline(always)]
fn scores_block(x: &[f32], rows: usize, t: &[f32], s: &mut [f32]) {
    let (d, m) = (x.len() / rows.max(1), s.len() / BLOCK_ROWS);
    if rows == BLOCK_ROWS {
        scores_rows4(x, t, s);
    } else {
        for r in 0..rows {
            scores_row(&x[r * d..(r + 1) * d], t, &mut s[r * m..(r + 1) * m]);
        }
    }
}

/// `o = Σ_j w_j r_j` over the rows `r_j` (each `o.len()` long) of `r` `[w.len(), o.len()]`.
#[inline(always)]
fn mix_row(w: &[f32], r: &[f32], o: &mut [f32]) {
    match o.len() {
        16 => mix_row_n::<16>(w, r, o),
        32 => mix_row_n::<32>(w, r, o),
        64 => mix_row_n::<64>(w, r, o),
        128 => mix_row_n::<128>(w, r, o),
        d => {
            o.fill(0.0);
            for (&wj, rj) in w.iter().zip(r.chunks_exact(d)) {
                for (o, &x) in o.iter_mut().zip(rj) {
                    *o = wj.mul_add(x, *o);
                }
            }
        }
    }
}

/// [`mix_row`] with the accumulators in registers: four of them, over every fourth row, so that
/// the additions do not wait on each other.
#[inline(always)]
fn mix_row_n<const D: usize>(w: &[f32], r: &[f32], o: &mut [f32]) {
    let mut acc = [[0f32; D]; 4];
    let mut w4 = w.chunks_exact(4);
    let mut r4 = r.chunks_exact(4 * D);
    for (w4, r4) in (&mut w4).zip(&mut r4) {
        for ((acc, &wj), rj) in acc.iter_mut().zip(w4).zip(r4.chunks_exact(D)) {
            for (a, &x) in acc.iter_mut().zip(rj) {
                *a = wj.mul_add(x, *a);
            }
        }
    }
    for (&wj, rj) in w4.remainder().iter().zip(r4.remainder().chunks_exact(D)) {
        for (a, &x) in acc[0].iter_mut().zip(rj) {
            *a = wj.mul_add(x, *a);
        }
    }
    for (c, o) in o.iter_mut().enumerate() {
        *o = (acc[0][c] + acc[1][c]) + (acc[2][c] + acc[3][c]);
    }
}

/// [`mix_row`] for the `rows` (1 to 4) weight rows of `w` `[4, m]` into `o` `[rows, d]`.
#[inline(always)]
fn mix_block(w: &[f32], rows: usize, r: &[f32], o: &mut [f32]) {
    let (m, d) = (w.len() / BLOCK_ROWS, o.len() / rows.max(1));
    match (rows == BLOCK_ROWS, d) {
        (true, 16) => mix_rows4_n::<16>(w, r, o),
        (true, 32) => mix_rows4_n::<32>(w, r, o),
        _ => {
            for (w_r, o_r) in w.chunks_exact(m.max(1)).zip(o.chunks_exact_mut(d.max(1))).take(rows)
            {
                mix_row(w_r, r, o_r);
            }
        }
    }
}

/// [`mix_row`] for four weight rows `w` `[4, m]` at once into `o` `[4, D]`: each row `r_j` is
/// read once for the four, and two accumulators per output row (even and odd `j`) keep eight
/// additions in flight.
#[inline(always)]
fn mix_rows4_n<const D: usize>(w: &[f32], r: &[f32], o: &mut [f32]) {
    let m = w.len() / 4;
    let w_rows = [&w[..m], &w[m..2 * m], &w[2 * m..3 * m], &w[3 * m..4 * m]];
    let (mut even, mut odd) = ([[0f32; D]; 4], [[0f32; D]; 4]);
    let mut pairs = r.chunks_exact(2 * D);
    let mut j = 0;
    for pair in &mut pairs {
        if j + 1 >= m {
            break;
        }
        let (ra, rb) = pair.split_at(D);
        for ((e, o), w_r) in even.iter_mut().zip(odd.iter_mut()).zip(&w_rows) {
            let (wa, wb) = (w_r[j], w_r[j + 1]);
            for (((e, o), &a), &b) in e.iter_mut().zip(o.iter_mut()).zip(ra).zip(rb) {
                *e = wa.mul_add(a, *e);
                *o = wb.mul_add(b, *o);
            }
        }
        j += 2;
    }
    if j < m {
        let last = &r[j * D..(j + 1) * D];
        for (e, w_r) in even.iter_mut().zip(&w_rows) {
            for (e, &a) in e.iter_mut().zip(last) {
                *e = w_r[j].mul_add(a, *e);
            }
        }
    }
    for ((o_r, e), od) in o.chunks_exact_mut(D).zip(&even).zip(&odd) {
        for ((o, &e), &od) in o_r.iter_mut().zip(e).zip(od) {
            *o = e + od;
        }
    }
}

/// `t_c += x_c w` for every row `t_c` (each `w.len()` long) of `t` `[x.len(), w.len()]`: the
/// rank-1 update `Tᵀ += w xᵀ` of a transposed accumulator, vectorised along `w` (the same
/// update on row-major `[w.len(), x.len()]` rows vectorised across them, with gathers).
#[inline(always)]
fn rank1_rows(x: &[f32], w: &[f32], t: &mut [f32]) {
    for (&xc, tc) in x.iter().zip(t.chunks_exact_mut(w.len().max(1))) {
        for (t, &w) in tc.iter_mut().zip(w) {
            *t = xc.mul_add(w, *t);
        }
    }
}

/// One head of `O = softmax(Q Kᵀ) V` (no scale): `q` `[n, d]`, `k_t` `[d, m]`, `v` `[m, d_v]`,
/// `out` `[n, d_v]`; `p` is [`BLOCK_ROWS`] `× m` floats of scratch.
#[inline(always)]
fn attention_forward_body(q: &[f32], k_t: &[f32], v: &[f32], out: &mut [f32], p: &mut [f32]) {
    let m = p.len() / BLOCK_ROWS;
    let (d, d_v) = (k_t.len() / m.max(1), v.len() / m.max(1));
    if m == 0 || d == 0 || d_v == 0 {
        out.fill(0.0);
        return;
    }
    let n = q.len() / d;
    for start in (0..n).step_by(BLOCK_ROWS) {
        let rows = (n - start).min(BLOCK_ROWS);
        scores_block(&q[start * d..(start + rows) * d], rows, k_t, p);
        for p_r in p.chunks_exact_mut(m).take(rows) {
            softmax_rows_body(p_r, m);
        }
        mix_block(p, rows, v, &mut out[start * d_v..(start + rows) * d_v]);
    }
}

/// The operands of one head's backward (all row-major, `n` queries, `m` keys).
pub(crate) struct HeadBackward<'a> {
    /// `q` `[n, d]`, `k` `[m, d]` and its transpose `[d, m]`, `v` transposed `[d_v, m]`.
    pub q: &'a [f32],
    pub k: &'a [f32],
    pub k_t: &'a [f32],
    pub v_t: &'a [f32],
    /// `dO` `[n, d_v]` and the row terms `D_i = dO_i · O_i` `[n]`.
    pub grad: &'a [f32],
    pub row_term: &'a [f32],
}

/// The gradients of one head: writes `dq` `[n, d]` and adds to the transposed `dk_t` `[d, m]`,
/// `dv_t` `[d_v, m]`; `p`, `ds` are [`BLOCK_ROWS`] `× m` floats of scratch each.
///
/// Per query row: `p = softmax(q_i Kᵀ)` (recomputed), `dp = dO_i Vᵀ`,
/// `ds = p ⊙ (dp − D_i)`, `dq_i = Σ_j ds_j k_j`; per block of rows `dkᵀ += Σ_i q_i dsᵀ`,
/// `dvᵀ += Σ_i dO_i pᵀ`.
#[inline(always)]
fn attention_backward_body(
    h: &HeadBackward<'_>,
    dq: &mut [f32],
    dk_t: &mut [f32],
    dv_t: &mut [f32],
    p: &mut [f32],
    ds: &mut [f32],
) {
    let m = p.len() / BLOCK_ROWS;
    let d = h.k.len() / m.max(1);
    let d_v = h.v_t.len() / m.max(1);
    if m == 0 || d == 0 || d_v == 0 {
        dq.fill(0.0);
        return;
    }
    let n = h.row_term.len();
    for start in (0..n).step_by(BLOCK_ROWS) {
        let rows = (n - start).min(BLOCK_ROWS);
        scores_block(&h.q[start * d..(start + rows) * d], rows, h.k_t, p);
        scores_block(&h.grad[start * d_v..(start + rows) * d_v], rows, h.v_t, ds);
        for r in 0..rows {
            let i = start + r;
            let (p_r, ds_r) = (&mut p[r * m..(r + 1) * m], &mut ds[r * m..(r + 1) * m]);
            softmax_rows_body(p_r, m);
            let row_term = h.row_term[i];
            for (ds, &p) in ds_r.iter_mut().zip(p_r.iter()) {
                *ds = p * (*ds - row_term);
            }
            // One row at a time here: with the four-row `mix_block` this backward measured 60 %
            // slower (`-- probe`: 68.6 against 41.9 ms forward + backward; cause not found),
            // while in the forward it saves a fifth.
            mix_row(ds_r, h.k, &mut dq[i * d..(i + 1) * d]);
        }
        let (q_block, g_block) = (&h.q[start * d..], &h.grad[start * d_v..]);
        if rows == BLOCK_ROWS {
            rank4_rows(&q_block[..4 * d], &ds[..4 * m], dk_t);
            rank4_rows(&g_block[..4 * d_v], &p[..4 * m], dv_t);
        } else {
            for r in 0..rows {
                rank1_rows(&q_block[r * d..(r + 1) * d], &ds[r * m..(r + 1) * m], dk_t);
                rank1_rows(&g_block[r * d_v..(r + 1) * d_v], &p[r * m..(r + 1) * m], dv_t);
            }
        }
    }
}

/// [`rank1_rows`] for four rows at once: `t_c += Σ_r x_rc w_r` with `x` `[4, d]`, `w` `[4, m]`,
/// `t` `[d, m]`.
#[inline(always)]
fn rank4_rows(x: &[f32], w: &[f32], t: &mut [f32]) {
    let (d, m) = (x.len() / 4, w.len() / 4);
    let (w0, rest) = w.split_at(m);
    let (w1, rest) = rest.split_at(m);
    let (w2, w3) = rest.split_at(m);
    for (c, tc) in t.chunks_exact_mut(m.max(1)).enumerate().take(d) {
        let (a, b, e, f) = (x[c], x[d + c], x[2 * d + c], x[3 * d + c]);
        for ((((t, &w0), &w1), &w2), &w3) in tc.iter_mut().zip(w0).zip(w1).zip(w2).zip(w3) {
            *t = fma4(a, w0, b, w1, e, w2, f, w3, *t);
        }
    }
}

// Compiled once per instruction set (the crate is built for baseline x86-64, where LLVM
// vectorises these loops 4 lanes wide at most), the bodies inlined into each version.

clothcorr_io::dispatched!(
    /// One head's forward, see [`attention_forward_body`].
    pub(crate) fn attention_forward(q: &[f32], k_t: &[f32], v: &[f32], out: &mut [f32], p: &mut [f32])
        => attention_forward_body
);

clothcorr_io::dispatched!(
    /// One head's backward, see [`attention_backward_body`].
    pub(crate) fn attention_backward(
        h: &HeadBackward<'_>,
        dq: &mut [f32],
        dk_t: &mut [f32],
        dv_t: &mut [f32],
        p: &mut [f32],
        ds: &mut [f32]
    ) => attention_backward_body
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
    fn softmax_matches_the_libm_formula() {
        let row_len = 150; // two full 64-lane chunks and a remainder
        let data: Vec<f32> =
            (0..row_len * 3).map(|i| ((i * 7919) % 113) as f32 * 0.37 - 20.0).collect();
        let mut ours = data.clone();
        softmax_rows_body(&mut ours, row_len);
        for (row, out) in data.chunks(row_len).zip(ours.chunks(row_len)) {
            let max = row.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b));
            let sum: f64 = row.iter().map(|&x| ((x - max) as f64).exp()).sum();
            for (&x, &y) in row.iter().zip(out) {
                let exact = ((x - max) as f64).exp() / sum;
                assert!((y as f64 - exact).abs() <= 1e-6 * exact + 1e-12, "{y} vs {exact}");
            }
        }
    }

    type BackwardFn =
        fn(&HeadBackward<'_>, &mut [f32], &mut [f32], &mut [f32], &mut [f32], &mut [f32]);

    #[test]
    fn every_instruction_set_gives_the_same_bits() {
        // d = 16 takes the register accumulator, d = 5 the generic loop; 37 keys leave a remainder.
        // 9 queries: two blocks of four rows and a remainder row.
        for (n, m, d) in [(9, 37, 16), (6, 37, 5)] {
            let values = |len: usize, salt: f32| -> Vec<f32> {
                (0..len).map(|i| (i as f32 * 0.731 + salt).sin()).collect()
            };
            let (q, k_t, v) = (values(n * d, 0.1), values(d * m, 0.2), values(m * d, 0.3));
            let (mut dispatched, mut baseline) = (vec![0f32; n * d], vec![0f32; n * d]);
            let mut p = vec![0f32; BLOCK_ROWS * m];
            attention_forward(&q, &k_t, &v, &mut dispatched, &mut p);
            attention_forward_body(&q, &k_t, &v, &mut baseline, &mut p);
            assert_eq!(dispatched, baseline);
            let (k, v_t, grad, row_term) =
                (values(m * d, 0.4), values(d * m, 0.5), values(n * d, 0.6), values(n, 0.7));
            let head = HeadBackward {
                q: &q,
                k: &k,
                k_t: &k_t,
                v_t: &v_t,
                grad: &grad,
                row_term: &row_term,
            };
            let run = |f: BackwardFn| {
                let (mut dq, mut dk, mut dv) =
                    (vec![0f32; n * d], vec![0f32; m * d], vec![0f32; m * d]);
                let (mut p, mut ds) = (vec![0f32; BLOCK_ROWS * m], vec![0f32; BLOCK_ROWS * m]);
                f(&head, &mut dq, &mut dk, &mut dv, &mut p, &mut ds);
                [dq, dk, dv]
            };
            assert_eq!(run(attention_backward), run(attention_backward_body));
        }
    }
}
