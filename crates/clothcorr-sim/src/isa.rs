//! Run-time choice of instruction set for the solver's hot loops.
//!
//! The crate is built for baseline x86-64 (SSE2), but most machines it runs on have AVX2 and
//! many AVX-512: their VEX / EVEX encodings take three operands (fewer register copies), and
//! AVX-512VL doubles the vector registers to 32 (fewer spills in the long loops). [`dispatched!`]
//! compiles a function once per instruction set and picks the best one the CPU has.
//!
//! The results keep their bits: the same IEEE operations in the same order whatever the
//! encoding. Rust never contracts `a * b + c` into a fused multiply-add unless `mul_add` is
//! written (this crate writes none), and `wide` chooses its intrinsics at its own compile time,
//! so enabling FMA adds instructions to choose from, not roundings.

use std::sync::atomic::{AtomicU8, Ordering};

/// An instruction set a [`dispatched!`] function has a version for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub(crate) enum Isa {
    /// Baseline x86-64 (or any other architecture): what the crate is built for.
    Baseline = 1,
    /// AVX2 and FMA.
    Avx2 = 2,
    /// AVX-512F and AVX-512VL (32 vector registers for 128-bit vectors too) and FMA.
    Avx512 = 3,
}

/// The chosen [`Isa`], 0 until [`isa`] first runs.
static CHOSEN: AtomicU8 = AtomicU8::new(0);

/// The best instruction set this CPU has, or the one `CLOTHCORR_SIM_ISA` (`baseline`, `avx2` or
/// `avx512`) names when the CPU has it: to compare the versions' speed and bits. Decided once;
/// afterwards one relaxed load.
#[inline]
pub(crate) fn isa() -> Isa {
    match CHOSEN.load(Ordering::Relaxed) {
        1 => Isa::Baseline,
        2 => Isa::Avx2,
        3 => Isa::Avx512,
        _ => {
            let chosen = choose();
            CHOSEN.store(chosen as u8, Ordering::Relaxed);
            chosen
        }
    }
}

/// Makes [`isa`] choose `isa` from now on (tests compare the versions; every version gives the
/// same bits, so tests running meanwhile are not disturbed).
#[cfg(test)]
pub(crate) fn force(isa: Isa) {
    CHOSEN.store(isa as u8, Ordering::Relaxed);
}

/// The versions this CPU can run, lowest first.
#[cfg(test)]
pub(crate) fn supported() -> Vec<Isa> {
    [Isa::Baseline, Isa::Avx2, Isa::Avx512]
        .into_iter()
        .filter(|&i| i as u8 <= detect() as u8)
        .collect()
}

#[cold]
fn choose() -> Isa {
    let best = detect();
    match std::env::var("CLOTHCORR_SIM_ISA").as_deref() {
        Ok("baseline") => Isa::Baseline,
        Ok("avx2") if best != Isa::Baseline => Isa::Avx2,
        _ => best,
    }
}

fn detect() -> Isa {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::is_x86_feature_detected as has;
        let v3 = has!("avx2")
            && has!("fma")
            && has!("bmi1")
            && has!("bmi2")
            && has!("lzcnt")
            && has!("popcnt");
        if v3 && has!("avx512f") && has!("avx512vl") && has!("avx512bw") && has!("avx512dq") {
            return Isa::Avx512;
        }
        if v3 {
            return Isa::Avx2;
        }
    }
    Isa::Baseline
}

/// `dispatched!(fn name(args) -> ret => body)` defines `name`, which calls `body` compiled for
/// the [`isa`] chosen: `body` must be `#[inline(always)]`, so it is compiled inside each
/// version, and so is everything it inlines. A function it calls out of line is compiled for
/// the baseline only, unless it is a `dispatched!` function itself.
///
/// Each version is out of line (`#[inline(never)]`), as the functions that became dispatched
/// ones were for register pressure or code layout; the choice is one relaxed load and a
/// branch per call. An argument's type may be `impl Trait` (the versions are generic too).
macro_rules! dispatched {
    ($(#[$doc:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)?
        => $body:path) => {
        $(#[$doc])*
        #[inline]
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[inline(never)]
            fn baseline($($arg: $ty),*) $(-> $ret)? {
                $body($($arg),*)
            }
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx512vl,avx512bw,avx512dq,avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
                #[inline(never)]
                fn avx512($($arg: $ty),*) $(-> $ret)? {
                    $body($($arg),*)
                }
                #[target_feature(enable = "avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
                #[inline(never)]
                fn avx2($($arg: $ty),*) $(-> $ret)? {
                    $body($($arg),*)
                }
                match $crate::isa::isa() {
                    // SAFETY: `isa` chooses AVX-512 only where the CPU has AVX-512F, -VL and FMA.
                    $crate::isa::Isa::Avx512 => return unsafe { avx512($($arg),*) },
                    // SAFETY: `isa` chooses AVX2 only where the CPU has AVX2 and FMA.
                    $crate::isa::Isa::Avx2 => return unsafe { avx2($($arg),*) },
                    $crate::isa::Isa::Baseline => {}
                }
            }
            baseline($($arg),*)
        }
    };
}
pub(crate) use dispatched;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_choice_is_supported() {
        // Not that it is stable: a test running meanwhile may `force` another one.
        assert!(isa() as u8 <= detect() as u8);
    }
}
