//! Run-time choice of instruction set for hot loops.
//!
//! The crates are built for baseline x86-64 (SSE2), but most machines they run on have AVX2 and
//! many AVX-512: their VEX / EVEX encodings take three operands (fewer register copies),
//! AVX-512VL doubles the vector registers to 32 (fewer spills in long loops), and loops LLVM
//! vectorises get wider. [`dispatched!`](crate::dispatched) compiles a function once per
//! instruction set and picks the best one the CPU has.
//!
//! The versions give the same bits when their code does the same IEEE operations in the same
//! order whatever the encoding: Rust never contracts `a * b + c` into a fused multiply-add
//! unless `mul_add` is written (and `mul_add` is one correctly rounded operation everywhere:
//! an FMA instruction, or libm's `fmaf` on the baseline), so enabling FMA adds instructions to
//! choose from, not roundings.

use std::sync::atomic::{AtomicU8, Ordering};

/// An instruction set a [`dispatched!`](crate::dispatched) function has a version for, lowest
/// first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
#[repr(u8)]
pub enum Isa {
    /// Baseline x86-64 (or any other architecture): what the crates are built for.
    Baseline = 1,
    /// AVX2, FMA, BMI1/2, LZCNT and POPCNT (x86-64-v3).
    Avx2 = 2,
    /// AVX-512F, -VL, -BW and -DQ on top of x86-64-v3 (x86-64-v4).
    Avx512 = 3,
}

/// The chosen [`Isa`], 0 until [`isa`] first runs.
static CHOSEN: AtomicU8 = AtomicU8::new(0);

/// The best instruction set this CPU has, or the lower one `CLOTHCORR_ISA` (`baseline` or
/// `avx2`) names: to compare the versions' speed and bits. Decided once; afterwards one relaxed
/// load. Never one the CPU lacks.
#[inline]
pub fn isa() -> Isa {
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

/// Makes [`isa`] choose `isa` from now on, if the CPU has it (tests and benchmarks compare the
/// versions; where every version gives the same bits, code running meanwhile is not
/// disturbed). Returns whether it did; a set the CPU lacks changes nothing.
pub fn force(isa: Isa) -> bool {
    if isa > detect() {
        return false;
    }
    CHOSEN.store(isa as u8, Ordering::Relaxed);
    true
}

/// The instruction sets this CPU can run, lowest first.
pub fn supported() -> Vec<Isa> {
    let best = detect();
    [Isa::Baseline, Isa::Avx2, Isa::Avx512].into_iter().filter(|&i| i <= best).collect()
}

#[cold]
fn choose() -> Isa {
    let best = detect();
    match std::env::var("CLOTHCORR_ISA").as_deref() {
        Ok("baseline") => Isa::Baseline,
        Ok("avx2") if best != Isa::Baseline => Isa::Avx2,
        _ => best,
    }
}

/// The best instruction set of this CPU.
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
/// the [`isa`](crate::isa::isa()) chosen: `body` must be `#[inline(always)]`, so it is compiled
/// inside each version, and so is everything it inlines. A function it calls out of line is
/// compiled for the baseline only, unless it is a `dispatched!` function itself.
///
/// `dispatched!(fn name(args) -> ret => path::body::<B | A2 | A512>)` calls `body::<B>` in the
/// baseline version, `body::<A2>` in the AVX2 one and `body::<A512>` in the AVX-512 one: for
/// code whose vector width follows the instruction set.
///
/// Each version is out of line (`#[inline(never)]`), as hot functions usually are for register
/// pressure or code layout; the choice is one relaxed load and a branch per call. An
/// argument's type may be `impl Trait` (the versions are generic too).
///
/// ```
/// #[inline(always)]
/// fn sum_body(x: &[f32]) -> f32 {
///     x.iter().sum()
/// }
/// clothcorr_io::dispatched!(
///     /// The sum of `x`, in order (the same bits in every version).
///     pub fn sum(x: &[f32]) -> f32 => sum_body
/// );
/// assert_eq!(sum(&[1.0, 2.0]), 3.0);
/// ```
#[macro_export]
macro_rules! dispatched {
    (@versions $(#[$doc:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),*) $(-> $ret:ty)?
        => [$($baseline:tt)*] [$($avx2:tt)*] [$($avx512:tt)*]) => {
        $(#[$doc])*
        #[inline]
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[inline(never)]
            fn baseline($($arg: $ty),*) $(-> $ret)? {
                $($baseline)*($($arg),*)
            }
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx512vl,avx512bw,avx512dq,avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
                #[inline(never)]
                fn avx512($($arg: $ty),*) $(-> $ret)? {
                    $($avx512)*($($arg),*)
                }
                #[target_feature(enable = "avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
                #[inline(never)]
                fn avx2($($arg: $ty),*) $(-> $ret)? {
                    $($avx2)*($($arg),*)
                }
                match $crate::isa::isa() {
                    // SAFETY: `isa` chooses AVX-512 only where the CPU has these features.
                    $crate::isa::Isa::Avx512 => return unsafe { avx512($($arg),*) },
                    // SAFETY: `isa` chooses AVX2 only where the CPU has these features.
                    $crate::isa::Isa::Avx2 => return unsafe { avx2($($arg),*) },
                    $crate::isa::Isa::Baseline => {}
                }
            }
            baseline($($arg),*)
        }
    };
    ($(#[$doc:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)?
        => $($body:ident)::+ ::<$baseline:ty | $avx2:ty | $avx512:ty>) => {
        $crate::dispatched!(@versions $(#[$doc])* $vis fn $name($($arg: $ty),*) $(-> $ret)?
            => [$($body)::+ ::<$baseline>] [$($body)::+ ::<$avx2>] [$($body)::+ ::<$avx512>]);
    };
    ($(#[$doc:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)?
        => $body:path) => {
        $crate::dispatched!(@versions $(#[$doc])* $vis fn $name($($arg: $ty),*) $(-> $ret)?
            => [$body] [$body] [$body]);
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    trait Width {
        const LANES: usize;
    }
    struct W4;
    struct W8;
    struct W16;
    impl Width for W4 {
        const LANES: usize = 4;
    }
    impl Width for W8 {
        const LANES: usize = 8;
    }
    impl Width for W16 {
        const LANES: usize = 16;
    }
    #[inline(always)]
    fn lanes_body<W: Width>(x: u32) -> (usize, u32) {
        (W::LANES, x)
    }
    crate::dispatched!(fn lanes(x: u32) -> (usize, u32) => lanes_body::<W4 | W8 | W16>);

    // One test: `force` is process-wide, and tests run in parallel.
    #[test]
    fn the_choice_is_supported_and_each_version_gets_its_own_instance() {
        assert!(isa() <= detect());
        assert!(supported().contains(&isa()));
        for isa in supported() {
            assert!(force(isa));
            let want = match isa {
                Isa::Baseline => 4,
                Isa::Avx2 => 8,
                Isa::Avx512 => 16,
            };
            assert_eq!(super::isa(), isa);
            assert_eq!(lanes(7), (want, 7));
        }
        assert!(force(Isa::Avx512) == (detect() == Isa::Avx512));
        assert!(force(detect()));
    }
}
