//! Time integration of a substep: the prediction (gravity, the speed clamp, `x += v h`) before
//! the constraints, and the velocity update with damping after them, fused with the table
//! contact. Both loops are written once over [`ParticleLanes`]: four particles per register in
//! the AVX-512 version, then one at a time.

use wide::f32x4;

use super::ClothSim;
use super::contacts::table_contact;
use crate::simd::{ParticleLanes, Particles1};

impl ClothSim {
    /// Saves the substep's start positions and moves the free particles by their velocities
    /// after gravity and the speed clamp, `W::P` particles at a time and the rest one by one.
    /// With `check` (a pair list to check) returns the lane-wise box of the free particles'
    /// displacements since the list's build (else an empty box).
    #[inline(always)]
    pub(super) fn predict<W: ParticleLanes>(&mut self, h: f32, check: bool) -> (f32x4, f32x4) {
        let p = &self.params;
        let args = (h, p.gravity * h, p.max_speed * p.max_speed);
        // With a pair list to check, the lane-wise box of the displacements since its build is
        // taken here, where the positions are at hand: the free particles' here, the grasped
        // ones' in `place_grasped` (every particle is one or the other). Min / max over the same
        // set, so the same box as a pass of its own (up to the sign of a zero, which no test
        // sees).
        let mut lo = f32x4::splat(f32::INFINITY);
        let mut hi = f32x4::splat(f32::NEG_INFINITY);
        let (x, prev, v, b) =
            (&mut self.x[..], &mut self.prev[..], &mut self.v[..], &self.x_at_build);
        let (l, h) = (&mut lo, &mut hi);
        let done = match W::here() {
            Some(w) if check => predict_particles::<W, true>(w, x, prev, v, b, args, l, h),
            Some(w) => predict_particles::<W, false>(w, x, prev, v, &[], args, l, h),
            None => 0,
        };
        if W::P > 1 {
            let (x, prev, v) = (&mut x[done..], &mut prev[done..], &mut v[done..]);
            let one = Particles1;
            if check {
                predict_particles::<_, true>(one, x, prev, v, &b[done..], args, l, h);
            } else {
                predict_particles::<_, false>(one, x, prev, v, &[], args, l, h);
            }
        }
        (lo, hi)
    }

    /// The velocities from the substep's displacements, damped, after the table contact, `W::P`
    /// particles at a time and the rest one by one.
    #[inline(always)]
    pub(super) fn update_velocities<W: ParticleLanes>(&mut self, h: f32) {
        let p = &self.params;
        // Lane 3: (w − w) · damp = 0, as `v` needs it.
        let damp = (1.0 - p.damping * h) / h;
        let table = (p.table_offset, p.table_static_friction, p.table_dynamic_friction);
        let (x, prev, v) = (&mut self.x[..], &self.prev[..], &mut self.v[..]);
        let done = match W::here() {
            Some(w) => contact_velocities(w, x, prev, v, table, damp),
            None => 0,
        };
        if W::P > 1 {
            let (x, prev, v) = (&mut x[done..], &prev[done..], &mut v[done..]);
            contact_velocities(Particles1, x, prev, v, table, damp);
        }
    }
}

/// The predict loop (save `prev`; for a free particle: `v -= (0, 0, g h)`, clamp the speed to
/// `sqrt(vmax2)`, `x += v h`; with `CHECK`, widen `lo` / `hi` by `x - build`) over the first
/// multiple of `L::P` particles; returns how many it did. `x`, `prev` and `v` have one length,
/// and so has `build` with `CHECK`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn predict_particles<L: ParticleLanes, const CHECK: bool>(
    lanes: L,
    x: &mut [[f32; 4]],
    prev: &mut [[f32; 4]],
    v: &mut [[f32; 4]],
    build: &[[f32; 4]],
    (h, gh, vmax2): (f32, f32, f32),
    lo: &mut f32x4,
    hi: &mut f32x4,
) -> usize {
    let n = x.len() - x.len() % L::P;
    assert!(prev.len() >= n && v.len() >= n && (!CHECK || build.len() >= n));
    let (xp, pp, vp, bp) = (x.as_mut_ptr(), prev.as_mut_ptr(), v.as_mut_ptr(), build.as_ptr());
    // Lane 3 of `v` is 0, so `x + v h` keeps the inverse mass.
    let (h, gv) = (lanes.splat(h), lanes.per_particle([0.0, 0.0, gh, 0.0]));
    let (vmax2, zero) = (lanes.splat(vmax2), lanes.splat(0.0));
    let mut bounds = lanes.box_start(*lo, *hi);
    // Groups counted, not `step_by(L::P)`: its bookkeeping cost the one-particle loops 5 %.
    for i in (0..n / L::P).map(|g| g * L::P) {
        // SAFETY: particles i..i + P are within `x`, `prev` and `v` (and `build` with `CHECK`):
        // i + P <= n and the lengths are asserted above.
        unsafe {
            let xv = lanes.load(xp.add(i));
            lanes.store(pp.add(i), xv);
            let free = lanes.gt(lanes.lane::<3>(xv), zero);
            let mut vv = lanes.load(vp.add(i)) - gv;
            let sq = vv * vv;
            let s2 = lanes.lane::<0>(sq) + lanes.lane::<1>(sq) + lanes.lane::<2>(sq);
            let clamp = lanes.gt(s2, vmax2);
            // Rare; the division and square root cost more than the rest of the loop.
            if lanes.any(clamp) {
                vv = lanes.select(clamp, lanes.scale(vv, lanes.sqrt(vmax2 / s2)), vv);
            }
            lanes.store_where(vp.add(i), free, vv);
            let nx = xv + lanes.scale(vv, h);
            lanes.store_where(xp.add(i), free, nx);
            if CHECK {
                let d = nx - lanes.load(bp.add(i));
                bounds = (lanes.min_where(free, bounds.0, d), lanes.max_where(free, bounds.1, d));
            }
        }
    }
    lanes.box_end(lo, hi, bounds);
    n
}

/// The last loop of a substep (the table contact, then `v = (x - prev) damp`) over the first
/// multiple of `L::P` particles; returns how many it did. `x`, `prev` and `v` have one length.
#[inline(always)]
fn contact_velocities<L: ParticleLanes>(
    lanes: L,
    x: &mut [[f32; 4]],
    prev: &[[f32; 4]],
    v: &mut [[f32; 4]],
    (z0, mu_s, mu_k): (f32, f32, f32),
    damp: f32,
) -> usize {
    let n = x.len() - x.len() % L::P;
    assert!(prev.len() >= n && v.len() >= n);
    let (xp, pp, vp) = (x.as_mut_ptr(), prev.as_ptr(), v.as_mut_ptr());
    let table = (lanes.splat(z0), lanes.splat(mu_s), lanes.splat(mu_k));
    let damp = lanes.splat(damp);
    // Groups counted, not `step_by(L::P)`: its bookkeeping cost the one-particle loops 5 %.
    for i in (0..n / L::P).map(|g| g * L::P) {
        // SAFETY: particles i..i + P are within `x`, `prev` and `v`: i + P <= n and the
        // lengths are asserted above.
        unsafe {
            let (xv, pv) = (lanes.load(xp.add(i)), lanes.load(pp.add(i)));
            // Whole vectors stored: the velocity's vector load right after scalar stores to
            // `x` could not be forwarded from them and stalled.
            let nx = match table_contact(lanes, xv, pv, table) {
                Some(nx) => {
                    lanes.store(xp.add(i), nx);
                    nx
                }
                None => xv,
            };
            lanes.store(vp.add(i), lanes.scale(nx - pv, damp));
        }
    }
    n
}
