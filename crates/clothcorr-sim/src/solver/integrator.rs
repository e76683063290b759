//! Time integration of a substep: the prediction (gravity, the speed clamp, `x += v h`) before
//! the constraints, and the velocity update with damping after them, fused with the table
//! contact.

use wide::f32x4;

use super::contacts::table_contact;
use super::{ClothSim, norm_sq4};

impl ClothSim {
    /// Saves the substep's start positions and moves the free particles by their velocities
    /// after gravity and the speed clamp. With `check` (a pair list to check) returns the
    /// lane-wise box of the free particles' displacements since the list's build (else an
    /// empty box).
    #[inline(always)]
    pub(super) fn predict(&mut self, h: f32, check: bool) -> (f32x4, f32x4) {
        let p = &self.params;
        let gh = p.gravity * h;
        let vmax2 = p.max_speed * p.max_speed;
        // One particle per SIMD vector: lane 3 of `v` is 0, so `x + v h` keeps the inverse mass.
        let (hv, gv) = (f32x4::splat(h), f32x4::from([0.0, 0.0, gh, 0.0]));
        let predict = |xi: &mut [f32; 4], vi: &mut [f32; 4]| {
            let mut v = f32x4::from(*vi) - gv;
            let s2 = norm_sq4(v);
            if s2 > vmax2 {
                v *= f32x4::splat((vmax2 / s2).sqrt());
            }
            *vi = v.into();
            *xi = (f32x4::from(*xi) + v * hv).into();
        };
        // With a pair list to check, the lane-wise box of the displacements since its build is
        // taken here, where the positions are at hand: the free particles' here, the grasped
        // ones' in `place_grasped` (every particle is one or the other). Min / max over the same
        // set, so the same box as a pass of its own (up to the sign of a zero, which no test
        // sees).
        let mut lo = f32x4::splat(f32::INFINITY);
        let mut hi = f32x4::splat(f32::NEG_INFINITY);
        // In the AVX-512 version four particles per register, with the same bits (`wide16`);
        // the loops below take the rest.
        let wide = avx512_here();
        let mut done = 0;
        #[cfg(target_arch = "x86_64")]
        if wide {
            let (x, prev, v, b) = (&mut self.x, &mut self.prev, &mut self.v, &self.x_at_build);
            let args = (h, gh, vmax2);
            // SAFETY: `avx512_here` is true only where `isa` chose AVX-512, which it does only
            // where the CPU has the features `wide16` is compiled for.
            done = unsafe {
                if check {
                    crate::wide16::predict::<true>(x, prev, v, b, args, &mut lo, &mut hi)
                } else {
                    crate::wide16::predict::<false>(x, prev, v, &[], args, &mut lo, &mut hi)
                }
            };
        }
        if check {
            let x = self.x[done..].iter_mut().zip(&self.x_at_build[done..]);
            for (((xi, bi), pi), vi) in x.zip(&mut self.prev[done..]).zip(&mut self.v[done..]) {
                *pi = *xi;
                if xi[3] > 0.0 {
                    predict(xi, vi);
                    let d = f32x4::from(*xi) - f32x4::from(*bi);
                    lo = lo.fast_min(d);
                    hi = hi.fast_max(d);
                }
            }
        } else {
            let x = self.x[done..].iter_mut();
            for ((xi, pi), vi) in x.zip(&mut self.prev[done..]).zip(&mut self.v[done..]) {
                *pi = *xi;
                if xi[3] > 0.0 {
                    predict(xi, vi);
                }
            }
        }
        (lo, hi)
    }

    /// The velocities from the substep's displacements, damped, after the table contact.
    #[inline(always)]
    pub(super) fn update_velocities(&mut self, h: f32) {
        let p = &self.params;
        // Table contact and the velocity update with damping, in one pass over the particles.
        // Lane 3: (w − w) · damp = 0, as `v` needs it.
        let damp = f32x4::splat((1.0 - p.damping * h) / h);
        let (z0, mu_s, mu_k) = (p.table_offset, p.table_static_friction, p.table_dynamic_friction);
        let wide = avx512_here();
        let mut done = 0;
        #[cfg(target_arch = "x86_64")]
        if wide {
            let damp = (1.0 - p.damping * h) / h;
            let (x, prev, v) = (&mut self.x, &self.prev, &mut self.v);
            // SAFETY: `avx512_here` is true only where `isa` chose AVX-512, which it does only
            // where the CPU has the features `wide16` is compiled for.
            done = unsafe { crate::wide16::contact_velocity(x, prev, v, (z0, mu_s, mu_k), damp) };
        }
        let x = self.x[done..].iter_mut();
        for ((xi, pi), vi) in x.zip(&self.prev[done..]).zip(&mut self.v[done..]) {
            // On a copy, stored whole: the velocity's vector load right after the contact's
            // scalar stores to `x` could not be forwarded from them and stalled.
            let mut x = *xi;
            table_contact(&mut x, pi, z0, mu_s, mu_k);
            *xi = x;
            *vi = ((f32x4::from(x) - f32x4::from(*pi)) * damp).into();
        }
    }
}

/// Whether `isa` chose AVX-512 (and so `wide16`'s loops may run).
#[inline(always)]
fn avx512_here() -> bool {
    #[cfg(target_arch = "x86_64")]
    return clothcorr_io::isa::isa() == clothcorr_io::isa::Isa::Avx512;
    #[cfg(not(target_arch = "x86_64"))]
    false
}
