//! The SIMD vectors the solver's kernels are written over, one width per instruction set: a
//! kernel's body is written once, generic over them, and `dispatched!` compiles each instance
//! inside the version for its set.
//!
//! A value of a wide type exists only where the CPU has its instruction set: the zero-sized
//! "lanes" types are made only by `here`, which asks the chosen [`isa`], and the vectors only by
//! their methods. So the methods may use those instructions without being `unsafe` themselves.
//! Inlined into a version compiled for the set, they become its instructions.

use wide::f32x4;

#[cfg(target_arch = "x86_64")]
use clothcorr_io::isa::{Isa, isa};
#[cfg(target_arch = "x86_64")]
use core::arch::x86_64::*;

/// Lanes of candidate coordinates for the pair search, of one instruction set: the squared
/// distances of `N` candidates at once, the ones below a bound as bits.
pub(crate) trait SearchLanes: Copy {
    /// `N` f32 lanes.
    type V: Copy
        + core::ops::Add<Output = Self::V>
        + core::ops::Sub<Output = Self::V>
        + core::ops::Mul<Output = Self::V>;
    /// The lanes of a [`V`](Self::V), stored.
    type Floats: AsRef<[f32]>;
    /// Lanes per vector.
    const N: usize;
    /// Floats a [`load`](Self::load) may read past the ones it is asked for: the padding a
    /// range needs after it.
    const OVERREAD: usize;
    /// This width, where the CPU has its instruction set.
    fn here() -> Option<Self>;
    /// `x` in every lane.
    fn splat(self, x: f32) -> Self::V;
    /// Lanes `0..min(rest, N)` from `p`; the others hold whatever [`lt_bits`](Self::lt_bits)
    /// with the same `rest` ignores.
    ///
    /// # Safety
    ///
    /// `rest` ≥ 1 and `p` is valid for reads of `min(N, rest + OVERREAD)` floats.
    unsafe fn load(self, p: *const f32, rest: usize) -> Self::V;
    /// Bit `l` set where lane `l < rest` has `a < b`, ordered (SSE's `cmpltps`: false for NaN).
    fn lt_bits(self, a: Self::V, b: Self::V, rest: usize) -> u32;
    /// The lanes of `v`.
    fn floats(self, v: Self::V) -> Self::Floats;
}

/// Four lanes: SSE on x86-64, whatever `wide` has elsewhere. Loads are whole vectors, so a range
/// needs three floats of padding after it.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Lanes4;

impl SearchLanes for Lanes4 {
    type V = f32x4;
    type Floats = [f32; 4];
    const N: usize = 4;
    const OVERREAD: usize = 3;

    #[inline(always)]
    fn here() -> Option<Self> {
        Some(Self)
    }

    #[inline(always)]
    fn splat(self, x: f32) -> f32x4 {
        f32x4::splat(x)
    }

    #[inline(always)]
    unsafe fn load(self, p: *const f32, _rest: usize) -> f32x4 {
        // SAFETY: the caller makes `p` valid for min(4, rest + 3) = 4 floats.
        f32x4::from(unsafe { p.cast::<[f32; 4]>().read_unaligned() })
    }

    #[inline(always)]
    fn lt_bits(self, a: f32x4, b: f32x4, rest: usize) -> u32 {
        let mut bits = a.simd_lt(b).to_bitmask();
        if rest < 4 {
            bits &= (1u32 << rest) - 1;
        }
        bits
    }

    #[inline(always)]
    fn floats(self, v: f32x4) -> [f32; 4] {
        v.to_array()
    }
}

/// Defines a wide vector type over an x86 register type with `+`, `-` and `*` as lanewise
/// IEEE operations.
#[cfg(target_arch = "x86_64")]
macro_rules! wide_vector {
    ($(#[$doc:meta])* $name:ident($reg:ty), $add:ident, $sub:ident, $mul:ident) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Copy)]
        pub(crate) struct $name($reg);

        impl core::ops::Add for $name {
            type Output = Self;
            #[inline(always)]
            fn add(self, o: Self) -> Self {
                // SAFETY: a value of this type exists only where the CPU has its instruction
                // set (made by its lanes type, which `here` gives only there).
                Self(unsafe { $add(self.0, o.0) })
            }
        }
        impl core::ops::Sub for $name {
            type Output = Self;
            #[inline(always)]
            fn sub(self, o: Self) -> Self {
                // SAFETY: as for `add`.
                Self(unsafe { $sub(self.0, o.0) })
            }
        }
        impl core::ops::Mul for $name {
            type Output = Self;
            #[inline(always)]
            fn mul(self, o: Self) -> Self {
                // SAFETY: as for `add`.
                Self(unsafe { $mul(self.0, o.0) })
            }
        }
    };
}

#[cfg(target_arch = "x86_64")]
wide_vector!(
    /// Eight f32 lanes in an AVX register.
    F32x8(__m256), _mm256_add_ps, _mm256_sub_ps, _mm256_mul_ps
);

#[cfg(target_arch = "x86_64")]
wide_vector!(
    /// Sixteen f32 lanes in an AVX-512 register.
    F32x16(__m512), _mm512_add_ps, _mm512_sub_ps, _mm512_mul_ps
);

/// Eight lanes with AVX2: masked loads (`vmaskmovps`) read only the lanes asked for, so no
/// padding is needed.
#[cfg(target_arch = "x86_64")]
#[derive(Debug, Clone, Copy)]
pub(crate) struct Lanes8(());

#[cfg(target_arch = "x86_64")]
impl SearchLanes for Lanes8 {
    type V = F32x8;
    type Floats = [f32; 8];
    const N: usize = 8;
    const OVERREAD: usize = 0;

    #[inline(always)]
    fn here() -> Option<Self> {
        (isa() >= Isa::Avx2).then_some(Self(()))
    }

    #[inline(always)]
    fn splat(self, x: f32) -> F32x8 {
        // SAFETY: `self` exists only where the CPU has AVX2.
        F32x8(unsafe { _mm256_set1_ps(x) })
    }

    #[inline(always)]
    unsafe fn load(self, p: *const f32, rest: usize) -> F32x8 {
        // SAFETY: `self` exists only where the CPU has AVX2; lanes below `rest` (sign bit set)
        // are loaded, the caller makes them readable, and masked-off lanes are not read
        // (`vmaskmovps` suppresses their faults).
        unsafe {
            let lane_index = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
            let mask = _mm256_cmpgt_epi32(_mm256_set1_epi32(rest.min(8) as i32), lane_index);
            F32x8(_mm256_maskload_ps(p, mask))
        }
    }

    #[inline(always)]
    fn lt_bits(self, a: F32x8, b: F32x8, rest: usize) -> u32 {
        // SAFETY: `self` exists only where the CPU has AVX2.
        let lt = unsafe { _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LT_OS>(a.0, b.0)) } as u32;
        lt & ((1 << rest.min(8)) - 1)
    }

    #[inline(always)]
    fn floats(self, v: F32x8) -> [f32; 8] {
        let mut out = [0f32; 8];
        // SAFETY: `self` exists only where the CPU has AVX2; `out` holds eight f32s.
        unsafe { _mm256_storeu_ps(out.as_mut_ptr(), v.0) };
        out
    }
}

/// Sixteen lanes with AVX-512: masked loads read only the lanes asked for (no padding needed),
/// so a range of up to sixteen particles takes one test.
#[cfg(target_arch = "x86_64")]
#[derive(Debug, Clone, Copy)]
pub(crate) struct Lanes16(());

#[cfg(target_arch = "x86_64")]
impl Lanes16 {
    /// Lanes `0..min(rest, 16)`.
    #[inline(always)]
    fn mask(rest: usize) -> __mmask16 {
        if rest >= 16 { !0 } else { (1 << rest) - 1 }
    }
}

#[cfg(target_arch = "x86_64")]
impl SearchLanes for Lanes16 {
    type V = F32x16;
    type Floats = [f32; 16];
    const N: usize = 16;
    const OVERREAD: usize = 0;

    #[inline(always)]
    fn here() -> Option<Self> {
        (isa() >= Isa::Avx512).then_some(Self(()))
    }

    #[inline(always)]
    fn splat(self, x: f32) -> F32x16 {
        // SAFETY: `self` exists only where the CPU has AVX-512.
        F32x16(unsafe { _mm512_set1_ps(x) })
    }

    #[inline(always)]
    unsafe fn load(self, p: *const f32, rest: usize) -> F32x16 {
        // SAFETY: `self` exists only where the CPU has AVX-512; the mask's lanes are the ones
        // the caller makes readable, and masked-off lanes are not read (AVX-512 suppresses
        // their faults).
        F32x16(unsafe { _mm512_maskz_loadu_ps(Self::mask(rest), p) })
    }

    #[inline(always)]
    fn lt_bits(self, a: F32x16, b: F32x16, rest: usize) -> u32 {
        // `_CMP_LT_OS`: the predicate of SSE's `cmpltps`, which the four lanes use.
        // SAFETY: `self` exists only where the CPU has AVX-512.
        unsafe { _mm512_mask_cmp_ps_mask::<_CMP_LT_OS>(Self::mask(rest), a.0, b.0) as u32 }
    }

    #[inline(always)]
    fn floats(self, v: F32x16) -> [f32; 16] {
        let mut out = [0f32; 16];
        // SAFETY: `self` exists only where the CPU has AVX-512; `out` holds sixteen f32s.
        unsafe { _mm512_storeu_ps(out.as_mut_ptr(), v.0) };
        out
    }
}

/// Particles per vector for the substep's per-particle loops, of one instruction set: each
/// particle's `[x, y, z, w]` in one 128-bit lane, so every particle sees the IEEE operations
/// of the one-particle code in the same order. A value per particle ([`S`](Self::S)) sits in
/// all four of its lanes, a yes / no per particle ([`M`](Self::M)) covers them all, a branch
/// on one particle becomes a mask over several, and a value a branch would not have computed
/// (a division by a zero length, say) is computed and then masked off: the same bits.
pub(crate) trait ParticleLanes: Copy {
    /// [`P`](Self::P) particles' `[x, y, z, w]`.
    type V: Copy
        + core::ops::Add<Output = Self::V>
        + core::ops::Sub<Output = Self::V>
        + core::ops::Mul<Output = Self::V>;
    /// A value per particle.
    type S: Copy
        + core::ops::Add<Output = Self::S>
        + core::ops::Sub<Output = Self::S>
        + core::ops::Mul<Output = Self::S>
        + core::ops::Div<Output = Self::S>;
    /// A yes / no per particle.
    type M: Copy + core::ops::BitAnd<Output = Self::M> + core::ops::Not<Output = Self::M>;
    /// Particles per vector.
    const P: usize;
    /// This width, where the CPU has its instruction set.
    fn here() -> Option<Self>;
    /// `x` for every particle.
    fn splat(self, x: f32) -> Self::S;
    /// `[x, y, z, w]` for every particle.
    fn per_particle(self, xyzw: [f32; 4]) -> Self::V;
    /// Particles `p[0..P]`.
    ///
    /// # Safety
    ///
    /// `p` is valid for reads of `P` particles.
    unsafe fn load(self, p: *const [f32; 4]) -> Self::V;
    /// Writes `v` to the particles `p[0..P]` where `m` holds.
    ///
    /// # Safety
    ///
    /// `p` is valid for writes of `P` particles.
    unsafe fn store_where(self, p: *mut [f32; 4], m: Self::M, v: Self::V);
    /// Writes `v` to the particles `p[0..P]`.
    ///
    /// # Safety
    ///
    /// `p` is valid for writes of `P` particles.
    unsafe fn store(self, p: *mut [f32; 4], v: Self::V);
    /// Lane `K` (0: x … 3: w) of each particle.
    fn lane<const K: usize>(self, v: Self::V) -> Self::S;
    /// Each particle's lanes times its `s`.
    fn scale(self, v: Self::V, s: Self::S) -> Self::V;
    /// The square root, correctly rounded.
    fn sqrt(self, s: Self::S) -> Self::S;
    /// `min(s, 1)`, and 1 where `s` is NaN (as `f32::min` and `minps` give).
    fn min_one(self, s: Self::S) -> Self::S;
    /// `a == b`, ordered (false for NaN).
    fn eq(self, a: Self::S, b: Self::S) -> Self::M;
    /// `a > b`, ordered.
    fn gt(self, a: Self::S, b: Self::S) -> Self::M;
    /// `a >= b`, ordered.
    fn ge(self, a: Self::S, b: Self::S) -> Self::M;
    /// `a <= b`, ordered.
    fn le(self, a: Self::S, b: Self::S) -> Self::M;
    /// Whether `m` holds for some particle.
    fn any(self, m: Self::M) -> bool;
    /// Whether work needed only where `m` holds may be skipped: one particle at a time skips
    /// it where `m` is false; four at a time do it and mask it off (cheaper than a branch
    /// that four particles make hard to predict).
    fn skips(self, m: Self::M) -> bool;
    /// `a` where `m` holds, else `b`, per particle.
    fn select(self, m: Self::M, a: Self::V, b: Self::V) -> Self::V;
    /// `b` with lanes x and y from `a` where `m` holds.
    fn select_xy(self, m: Self::M, a: Self::V, b: Self::V) -> Self::V;
    /// `b` with lane z set to `z` where `m` holds.
    fn select_z(self, m: Self::M, z: Self::S, b: Self::V) -> Self::V;
    /// Lane-wise `minps(acc, d)` where `m` holds, else `acc`.
    fn min_where(self, m: Self::M, acc: Self::V, d: Self::V) -> Self::V;
    /// Lane-wise `maxps(acc, d)` where `m` holds, else `acc`.
    fn max_where(self, m: Self::M, acc: Self::V, d: Self::V) -> Self::V;
    /// The accumulator of a lane-wise box that [`box_end`](Self::box_end) adds to `lo`, `hi`.
    fn box_start(self, lo: f32x4, hi: f32x4) -> (Self::V, Self::V);
    /// Adds the box `acc` of [`box_start`](Self::box_start) to `lo`, `hi`.
    fn box_end(self, lo: &mut f32x4, hi: &mut f32x4, acc: (Self::V, Self::V));
}

/// One particle per `f32x4`, portable; per-particle values are `f32`s and masks `bool`s, so
/// its loops are the plain one-particle code.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Particles1;

impl ParticleLanes for Particles1 {
    type V = f32x4;
    type S = f32;
    type M = bool;
    const P: usize = 1;

    #[inline(always)]
    fn here() -> Option<Self> {
        Some(Self)
    }

    #[inline(always)]
    fn splat(self, x: f32) -> f32 {
        x
    }

    #[inline(always)]
    fn per_particle(self, xyzw: [f32; 4]) -> f32x4 {
        f32x4::from(xyzw)
    }

    #[inline(always)]
    unsafe fn load(self, p: *const [f32; 4]) -> f32x4 {
        // SAFETY: the caller makes `p` valid for reads of one particle.
        f32x4::from(unsafe { p.read() })
    }

    #[inline(always)]
    unsafe fn store_where(self, p: *mut [f32; 4], m: bool, v: f32x4) {
        if m {
            // SAFETY: the caller makes `p` valid for writes of one particle.
            unsafe { p.write(v.into()) };
        }
    }

    #[inline(always)]
    unsafe fn store(self, p: *mut [f32; 4], v: f32x4) {
        // SAFETY: the caller makes `p` valid for writes of one particle.
        unsafe { p.write(v.into()) };
    }

    #[inline(always)]
    fn lane<const K: usize>(self, v: f32x4) -> f32 {
        v.to_array()[K]
    }

    #[inline(always)]
    fn scale(self, v: f32x4, s: f32) -> f32x4 {
        v * f32x4::splat(s)
    }

    #[inline(always)]
    fn sqrt(self, s: f32) -> f32 {
        s.sqrt()
    }

    #[inline(always)]
    fn min_one(self, s: f32) -> f32 {
        s.min(1.0)
    }

    #[inline(always)]
    fn eq(self, a: f32, b: f32) -> bool {
        a == b
    }

    #[inline(always)]
    fn gt(self, a: f32, b: f32) -> bool {
        a > b
    }

    #[inline(always)]
    fn ge(self, a: f32, b: f32) -> bool {
        a >= b
    }

    #[inline(always)]
    fn le(self, a: f32, b: f32) -> bool {
        a <= b
    }

    #[inline(always)]
    fn any(self, m: bool) -> bool {
        m
    }

    #[inline(always)]
    fn skips(self, m: bool) -> bool {
        !m
    }

    #[inline(always)]
    fn select(self, m: bool, a: f32x4, b: f32x4) -> f32x4 {
        if m { a } else { b }
    }

    #[inline(always)]
    fn select_xy(self, m: bool, a: f32x4, b: f32x4) -> f32x4 {
        if !m {
            return b;
        }
        let (a, b) = (a.to_array(), b.to_array());
        f32x4::from([a[0], a[1], b[2], b[3]])
    }

    #[inline(always)]
    fn select_z(self, m: bool, z: f32, b: f32x4) -> f32x4 {
        if !m {
            return b;
        }
        let mut b = b.to_array();
        b[2] = z;
        f32x4::from(b)
    }

    #[inline(always)]
    fn min_where(self, m: bool, acc: f32x4, d: f32x4) -> f32x4 {
        if m { acc.fast_min(d) } else { acc }
    }

    #[inline(always)]
    fn max_where(self, m: bool, acc: f32x4, d: f32x4) -> f32x4 {
        if m { acc.fast_max(d) } else { acc }
    }

    #[inline(always)]
    fn box_start(self, lo: f32x4, hi: f32x4) -> (f32x4, f32x4) {
        // The box itself: the particles widen it one after another.
        (lo, hi)
    }

    #[inline(always)]
    fn box_end(self, lo: &mut f32x4, hi: &mut f32x4, acc: (f32x4, f32x4)) {
        (*lo, *hi) = acc;
    }
}

#[cfg(target_arch = "x86_64")]
wide_vector!(
    /// Sixteen f32 lanes in an AVX-512 register, four particles' values: one of them per
    /// particle, in all four of its lanes.
    PerParticle4(__m512), _mm512_add_ps, _mm512_sub_ps, _mm512_mul_ps
);

#[cfg(target_arch = "x86_64")]
impl core::ops::Div for PerParticle4 {
    type Output = Self;
    #[inline(always)]
    fn div(self, o: Self) -> Self {
        // SAFETY: a value of this type exists only where the CPU has AVX-512.
        Self(unsafe { _mm512_div_ps(self.0, o.0) })
    }
}

/// A yes / no for each of four particles, in each of their lanes' bits.
#[cfg(target_arch = "x86_64")]
#[derive(Debug, Clone, Copy)]
pub(crate) struct Mask4(__mmask16);

#[cfg(target_arch = "x86_64")]
impl core::ops::BitAnd for Mask4 {
    type Output = Self;
    #[inline(always)]
    fn bitand(self, o: Self) -> Self {
        Self(self.0 & o.0)
    }
}

#[cfg(target_arch = "x86_64")]
impl core::ops::Not for Mask4 {
    type Output = Self;
    #[inline(always)]
    fn not(self) -> Self {
        Self(!self.0)
    }
}

/// Four particles per AVX-512 register, each in its own 128-bit lane.
#[cfg(target_arch = "x86_64")]
#[derive(Debug, Clone, Copy)]
pub(crate) struct Particles4(());

/// Lanes x and y of each particle.
#[cfg(target_arch = "x86_64")]
const XY: __mmask16 = 0x3333;
/// Lane z of each particle.
#[cfg(target_arch = "x86_64")]
const Z: __mmask16 = 0x4444;

#[cfg(target_arch = "x86_64")]
impl ParticleLanes for Particles4 {
    type V = F32x16;
    type S = PerParticle4;
    type M = Mask4;
    const P: usize = 4;

    #[inline(always)]
    fn here() -> Option<Self> {
        (isa() >= Isa::Avx512).then_some(Self(()))
    }

    #[inline(always)]
    fn splat(self, x: f32) -> PerParticle4 {
        // SAFETY: `self` exists only where the CPU has AVX-512.
        PerParticle4(unsafe { _mm512_set1_ps(x) })
    }

    #[inline(always)]
    fn per_particle(self, [a, b, c, d]: [f32; 4]) -> F32x16 {
        // SAFETY: `self` exists only where the CPU has AVX-512.
        F32x16(unsafe { _mm512_setr_ps(a, b, c, d, a, b, c, d, a, b, c, d, a, b, c, d) })
    }

    #[inline(always)]
    unsafe fn load(self, p: *const [f32; 4]) -> F32x16 {
        // SAFETY: `self` exists only where the CPU has AVX-512; the caller makes `p` valid for reads of four particles.
        F32x16(unsafe { _mm512_loadu_ps(p.cast()) })
    }

    #[inline(always)]
    unsafe fn store_where(self, p: *mut [f32; 4], m: Mask4, v: F32x16) {
        // SAFETY: `self` exists only where the CPU has AVX-512; the caller makes `p` valid for writes of four particles.
        unsafe { _mm512_mask_storeu_ps(p.cast(), m.0, v.0) };
    }

    #[inline(always)]
    unsafe fn store(self, p: *mut [f32; 4], v: F32x16) {
        // SAFETY: `self` exists only where the CPU has AVX-512; the caller makes `p` valid for writes of four particles.
        unsafe { _mm512_storeu_ps(p.cast(), v.0) };
    }

    #[inline(always)]
    fn lane<const K: usize>(self, v: F32x16) -> PerParticle4 {
        // In-lane broadcasts (`vpermilps`); `K` is a constant, so one arm remains.
        // SAFETY: `self` exists only where the CPU has AVX-512.
        PerParticle4(unsafe {
            match K {
                0 => _mm512_permute_ps::<0x00>(v.0),
                1 => _mm512_permute_ps::<0x55>(v.0),
                2 => _mm512_permute_ps::<0xAA>(v.0),
                _ => _mm512_permute_ps::<0xFF>(v.0),
            }
        })
    }

    #[inline(always)]
    fn scale(self, v: F32x16, s: PerParticle4) -> F32x16 {
        // SAFETY: `self` exists only where the CPU has AVX-512.
        F32x16(unsafe { _mm512_mul_ps(v.0, s.0) })
    }

    #[inline(always)]
    fn sqrt(self, s: PerParticle4) -> PerParticle4 {
        // SAFETY: `self` exists only where the CPU has AVX-512.
        PerParticle4(unsafe { _mm512_sqrt_ps(s.0) })
    }

    #[inline(always)]
    fn min_one(self, s: PerParticle4) -> PerParticle4 {
        // `minps` gives its second operand for a NaN, as `f32::min(NaN, 1.0)` gives 1.
        // SAFETY: `self` exists only where the CPU has AVX-512.
        PerParticle4(unsafe { _mm512_min_ps(s.0, _mm512_set1_ps(1.0)) })
    }

    #[inline(always)]
    fn eq(self, a: PerParticle4, b: PerParticle4) -> Mask4 {
        // SAFETY: `self` exists only where the CPU has AVX-512.
        Mask4(unsafe { _mm512_cmp_ps_mask::<_CMP_EQ_OQ>(a.0, b.0) })
    }

    #[inline(always)]
    fn gt(self, a: PerParticle4, b: PerParticle4) -> Mask4 {
        // SAFETY: `self` exists only where the CPU has AVX-512.
        Mask4(unsafe { _mm512_cmp_ps_mask::<_CMP_GT_OQ>(a.0, b.0) })
    }

    #[inline(always)]
    fn ge(self, a: PerParticle4, b: PerParticle4) -> Mask4 {
        // SAFETY: `self` exists only where the CPU has AVX-512.
        Mask4(unsafe { _mm512_cmp_ps_mask::<_CMP_GE_OQ>(a.0, b.0) })
    }

    #[inline(always)]
    fn le(self, a: PerParticle4, b: PerParticle4) -> Mask4 {
        // SAFETY: `self` exists only where the CPU has AVX-512.
        Mask4(unsafe { _mm512_cmp_ps_mask::<_CMP_LE_OQ>(a.0, b.0) })
    }

    #[inline(always)]
    fn any(self, m: Mask4) -> bool {
        m.0 != 0
    }

    #[inline(always)]
    fn skips(self, _m: Mask4) -> bool {
        false
    }

    #[inline(always)]
    fn select(self, m: Mask4, a: F32x16, b: F32x16) -> F32x16 {
        // SAFETY: `self` exists only where the CPU has AVX-512.
        F32x16(unsafe { _mm512_mask_mov_ps(b.0, m.0, a.0) })
    }

    #[inline(always)]
    fn select_xy(self, m: Mask4, a: F32x16, b: F32x16) -> F32x16 {
        // SAFETY: `self` exists only where the CPU has AVX-512.
        F32x16(unsafe { _mm512_mask_mov_ps(b.0, m.0 & XY, a.0) })
    }

    #[inline(always)]
    fn select_z(self, m: Mask4, z: PerParticle4, b: F32x16) -> F32x16 {
        // SAFETY: `self` exists only where the CPU has AVX-512.
        F32x16(unsafe { _mm512_mask_mov_ps(b.0, m.0 & Z, z.0) })
    }

    #[inline(always)]
    fn min_where(self, m: Mask4, acc: F32x16, d: F32x16) -> F32x16 {
        // SAFETY: `self` exists only where the CPU has AVX-512.
        F32x16(unsafe { _mm512_mask_min_ps(acc.0, m.0, acc.0, d.0) })
    }

    #[inline(always)]
    fn max_where(self, m: Mask4, acc: F32x16, d: F32x16) -> F32x16 {
        // SAFETY: `self` exists only where the CPU has AVX-512.
        F32x16(unsafe { _mm512_mask_max_ps(acc.0, m.0, acc.0, d.0) })
    }

    #[inline(always)]
    fn box_start(self, _lo: f32x4, _hi: f32x4) -> (F32x16, F32x16) {
        // SAFETY: `self` exists only where the CPU has AVX-512.
        unsafe {
            (F32x16(_mm512_set1_ps(f32::INFINITY)), F32x16(_mm512_set1_ps(f32::NEG_INFINITY)))
        }
    }

    #[inline(always)]
    fn box_end(self, lo: &mut f32x4, hi: &mut f32x4, (lo16, hi16): (F32x16, F32x16)) {
        // The box is a min / max over the same set as particle by particle, in another order:
        // the same box up to the sign of a zero (which `maintain_pairs` does not see).
        let (mut l, mut u) = ([0.0f32; 16], [0.0f32; 16]);
        // SAFETY: `self` exists only where the CPU has AVX-512; `l` and `u` hold 16 floats each.
        unsafe {
            _mm512_storeu_ps(l.as_mut_ptr(), lo16.0);
            _mm512_storeu_ps(u.as_mut_ptr(), hi16.0);
        }
        for k in 0..4 {
            let (lk, uk) = (&l[4 * k..4 * k + 4], &u[4 * k..4 * k + 4]);
            *lo = lo.fast_min(f32x4::from([lk[0], lk[1], lk[2], lk[3]]));
            *hi = hi.fast_max(f32x4::from([uk[0], uk[1], uk[2], uk[3]]));
        }
    }
}
