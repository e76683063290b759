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
