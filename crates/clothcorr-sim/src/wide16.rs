//! The substep's per-particle loops with four particles per AVX-512 register.
//!
//! `substep` holds one particle per `f32x4` (x, y, z, inverse mass); here one 512-bit register
//! holds four, each in its own 128-bit lane, and every lane sees exactly the IEEE operations of
//! the four-lane code in the same order: the sums over a particle's lanes (`norm_sq4`'s
//! `(s0 + s1) + s2`, the table contact's `dx² + dy²`) add in-lane broadcasts (`vpermilps`) in
//! that order, a branch becomes a mask, and a value a branch would not have computed (a
//! division by a zero length, say) is computed and then masked off. So the bits are those of
//! the four-lane loops.

use core::arch::x86_64::*;

use wide::f32x4;

/// Lanes x and y of each particle.
const XY: __mmask16 = 0x3333;
/// Lane z of each particle.
const Z: __mmask16 = 0x4444;

/// Lane `L` of each particle in all four of its lanes.
macro_rules! lane {
    ($v:expr, 0) => {
        _mm512_permute_ps::<0x00>($v)
    };
    ($v:expr, 1) => {
        _mm512_permute_ps::<0x55>($v)
    };
    ($v:expr, 2) => {
        _mm512_permute_ps::<0xAA>($v)
    };
    ($v:expr, 3) => {
        _mm512_permute_ps::<0xFF>($v)
    };
}

/// `[a, b, c, d]` in each particle's lanes.
#[inline]
#[target_feature(enable = "avx512f")]
fn per_particle(a: f32, b: f32, c: f32, d: f32) -> __m512 {
    _mm512_setr_ps(a, b, c, d, a, b, c, d, a, b, c, d, a, b, c, d)
}

/// The predict loop of `substep` (save `prev`; for a free particle: `v -= (0, 0, g h)`, clamp
/// the speed to `sqrt(vmax2)`, `x += v h`; with `CHECK`, widen `lo` / `hi` by `x - build`) over
/// the first multiple of four particles; returns how many it did.
///
/// `x`, `prev` and `v` have one length, and so has `build` with `CHECK`.
#[inline]
#[target_feature(enable = "avx512f,avx512vl,avx512bw,avx512dq,avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
pub(crate) fn predict<const CHECK: bool>(
    x: &mut [[f32; 4]],
    prev: &mut [[f32; 4]],
    v: &mut [[f32; 4]],
    build: &[[f32; 4]],
    (h, gh, vmax2): (f32, f32, f32),
    lo: &mut f32x4,
    hi: &mut f32x4,
) -> usize {
    let n = x.len() - x.len() % 4;
    assert!(prev.len() >= n && v.len() >= n && (!CHECK || build.len() >= n));
    let (xp, pp, vp, bp) = (
        x.as_mut_ptr().cast::<f32>(),
        prev.as_mut_ptr().cast::<f32>(),
        v.as_mut_ptr().cast::<f32>(),
        build.as_ptr().cast::<f32>(),
    );
    let (hv, gv, vmax2v) =
        (_mm512_set1_ps(h), per_particle(0.0, 0.0, gh, 0.0), _mm512_set1_ps(vmax2));
    let mut lo16 = _mm512_set1_ps(f32::INFINITY);
    let mut hi16 = _mm512_set1_ps(f32::NEG_INFINITY);
    for i in (0..n).step_by(4) {
        let o = 4 * i;
        // SAFETY: particles i..i + 4 (floats 4i..4i + 16) are within `x`, `prev` and `v` (and
        // `build` with `CHECK`): i + 4 <= n and the lengths are asserted above.
        unsafe {
            let xv = _mm512_loadu_ps(xp.add(o));
            _mm512_storeu_ps(pp.add(o), xv);
            let free = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(lane!(xv, 3), _mm512_setzero_ps());
            let mut vv = _mm512_sub_ps(_mm512_loadu_ps(vp.add(o)), gv);
            let sq = _mm512_mul_ps(vv, vv);
            let s2 = _mm512_add_ps(_mm512_add_ps(lane!(sq, 0), lane!(sq, 1)), lane!(sq, 2));
            let clamp = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(s2, vmax2v);
            // Rare; a 512-bit division and square root cost more than the rest of the loop.
            if clamp != 0 {
                let f = _mm512_sqrt_ps(_mm512_div_ps(vmax2v, s2));
                vv = _mm512_mask_mul_ps(vv, clamp, vv, f);
            }
            _mm512_mask_storeu_ps(vp.add(o), free, vv);
            let nx = _mm512_add_ps(xv, _mm512_mul_ps(vv, hv));
            _mm512_mask_storeu_ps(xp.add(o), free, nx);
            if CHECK {
                let d = _mm512_sub_ps(nx, _mm512_loadu_ps(bp.add(o)));
                lo16 = _mm512_mask_min_ps(lo16, free, lo16, d);
                hi16 = _mm512_mask_max_ps(hi16, free, hi16, d);
            }
        }
    }
    if CHECK {
        // The box is a min / max over the same set as particle by particle, in another order:
        // the same box up to the sign of a zero (which `maintain_pairs` does not see).
        let (mut l, mut u) = ([0.0f32; 16], [0.0f32; 16]);
        // SAFETY: `l` and `u` hold 16 floats each.
        unsafe {
            _mm512_storeu_ps(l.as_mut_ptr(), lo16);
            _mm512_storeu_ps(u.as_mut_ptr(), hi16);
        }
        for k in 0..4 {
            let (lk, uk) = (&l[4 * k..4 * k + 4], &u[4 * k..4 * k + 4]);
            *lo = lo.fast_min(f32x4::from([lk[0], lk[1], lk[2], lk[3]]));
            *hi = hi.fast_max(f32x4::from([uk[0], uk[1], uk[2], uk[3]]));
        }
    }
    n
}

/// The last loop of `substep` (table contact as `table_contact`, then `v = (x - prev) damp`)
/// over the first multiple of four particles; returns how many it did. `x`, `prev` and `v`
/// have one length.
#[inline]
#[target_feature(enable = "avx512f,avx512vl,avx512bw,avx512dq,avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
pub(crate) fn contact_velocity(
    x: &mut [[f32; 4]],
    prev: &[[f32; 4]],
    v: &mut [[f32; 4]],
    (z0, mu_s, mu_k): (f32, f32, f32),
    damp: f32,
) -> usize {
    let n = x.len() - x.len() % 4;
    assert!(prev.len() >= n && v.len() >= n);
    let (xp, pp, vp) =
        (x.as_mut_ptr().cast::<f32>(), prev.as_ptr().cast::<f32>(), v.as_mut_ptr().cast::<f32>());
    let (z0v, mu_sv, mu_kv) = (_mm512_set1_ps(z0), _mm512_set1_ps(mu_s), _mm512_set1_ps(mu_k));
    let (one, dampv) = (_mm512_set1_ps(1.0), _mm512_set1_ps(damp));
    for i in (0..n).step_by(4) {
        let o = 4 * i;
        // SAFETY: particles i..i + 4 (floats 4i..4i + 16) are within `x`, `prev` and `v`:
        // i + 4 <= n and the lengths are asserted above.
        unsafe {
            let xv = _mm512_loadu_ps(xp.add(o));
            let pv = _mm512_loadu_ps(pp.add(o));
            // `table_contact` returns early where w == 0 or z >= z0 (false for a NaN, as here).
            let z = lane!(xv, 2);
            let active = _mm512_cmp_ps_mask::<_CMP_NEQ_UQ>(lane!(xv, 3), _mm512_setzero_ps())
                & _mm512_cmp_ps_mask::<_CMP_NGE_UQ>(z, z0v);
            if active == 0 {
                // No contact: skip the division and square root.
                _mm512_storeu_ps(vp.add(o), _mm512_mul_ps(_mm512_sub_ps(xv, pv), dampv));
                continue;
            }
            let pen = _mm512_sub_ps(z0v, z);
            let d = _mm512_sub_ps(xv, pv);
            let sq = _mm512_mul_ps(d, d);
            let lt = _mm512_sqrt_ps(_mm512_add_ps(lane!(sq, 0), lane!(sq, 1)));
            let stick = _mm512_cmp_ps_mask::<_CMP_LE_OQ>(lt, _mm512_mul_ps(mu_sv, pen));
            // `minps` gives its second operand for a NaN, as `f32::min(NaN, 1.0)` gives 1.
            let f = _mm512_min_ps(_mm512_div_ps(_mm512_mul_ps(mu_kv, pen), lt), one);
            let slide = _mm512_sub_ps(xv, _mm512_mul_ps(d, f));
            let mut nx = _mm512_mask_mov_ps(xv, active & XY & !stick, slide);
            nx = _mm512_mask_mov_ps(nx, active & XY & stick, pv);
            nx = _mm512_mask_mov_ps(nx, active & Z, z0v);
            _mm512_storeu_ps(xp.add(o), nx);
            _mm512_storeu_ps(vp.add(o), _mm512_mul_ps(_mm512_sub_ps(nx, pv), dampv));
        }
    }
    n
}
