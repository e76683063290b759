//! Contacts: the self-collision pair list (a Verlet list over the cell grid's pairs), the
//! collision passes that push touching pairs apart, their velocity response (inelastic, with
//! Coulomb friction) and the table contact.

use wide::f32x4;

use super::{ClothSim, max_norm_sq, norm_sq4};
use crate::simd::ParticleLanes;
use clothcorr_io::dispatched;

/// Pairs this much farther apart than the collision distance in a substep's first collision
/// pass are left out of its later passes, m. Revisiting only the touching pairs let a crumpled
/// towel keep a pair 2.7 mm apart: pushes close gaps of about a millimetre, rarely more.
const NEAR_MARGIN: f32 = 0.0015;

impl ClothSim {
    /// Rebuilds the self-collision pair list once some particle has moved more than half the
    /// skin relative to the others since the last build. Moving relative to the centre of the
    /// displacements' bounding box, not to zero: a towel carried by a picker moves mostly as a
    /// whole, and a common shift changes no distance.
    // Out of line (a `dispatched!` function): inlined into `substep` its loops ran short of
    // registers.
    #[inline(always)]
    fn maintain_pairs_body(&mut self, lo: f32x4, hi: f32x4) {
        let half_skin = 0.5 * self.params.collision_skin;
        if self.pairs_valid {
            // `lo`, `hi`: the lane-wise min / max of the displacements since the build (lane 3
            // unused; positions are finite), taken in `substep`'s predict loop.
            let (x, b) = (&self.x, &self.x_at_build);
            // Every displacement lies within half the box's diagonal of its centre: when that
            // is well inside the limit (the margin covers rounding), the exact test below would
            // pass too, and its pass over the particles is skipped.
            let half_diag = f32x4::splat(0.5) * (hi - lo);
            if norm_sq4(half_diag) <= 0.999 * half_skin * half_skin {
                return;
            }
            let c = f32x4::splat(0.5) * (lo + hi);
            let worst = max_norm_sq(x.len(), |i| f32x4::from(x[i]) - f32x4::from(b[i]) - c);
            if worst <= half_skin * half_skin {
                return;
            }
        }
        let radius = self.params.collision_distance + self.params.collision_skin;
        let x = &self.x;
        self.grid.build(|i| [x[i][0], x[i][1], x[i][2]], x.len(), radius);
        let r2 = radius * radius;
        let ring = self.params.collision_filter_ring as u16;
        // The slice and the list moved into the closure: captured by reference, the slice's
        // pointer and length would be reloaded after every push.
        let grid_rc = &self.grid_rc[..];
        let pairs = &mut self.pairs;
        pairs.clear();
        self.grid.for_each_pair_within(r2, move |i, j, _| {
            let (ga, gb) = (grid_rc[i as usize], grid_rc[j as usize]);
            if ga[0].abs_diff(gb[0]) > ring || ga[1].abs_diff(gb[1]) > ring {
                pairs.push([i.min(j), i.max(j)]);
            }
        });
        self.x_at_build.clear();
        self.x_at_build.extend_from_slice(x);
        self.pairs_valid = true;
        self.counters.pair_list_rebuilds += 1;
    }

    /// Number of cached self-collision candidate pairs.
    pub fn collision_pair_count(&self) -> usize {
        self.pairs.len()
    }

    /// The substep's self-collision passes: the first over the whole pair list, the later ones
    /// over the pairs it found touching or nearly so.
    #[inline(always)]
    pub(super) fn solve_collisions(&mut self) {
        let p = &self.params;
        self.contacts.clear();
        // Later passes revisit only the pairs the first found within NEAR_MARGIN of touching: a
        // pass over the whole list (11 600 pairs on a folded towel, most of them a skin apart)
        // cost three times the constraint projection, and pushes rarely close a gap of a whole
        // skin.
        self.touching.clear();
        let near = (p.collision_distance + NEAR_MARGIN).powi(2);
        solve_self_collisions(
            &mut self.x,
            &self.pairs,
            p.collision_distance,
            p.table_offset,
            &mut self.contacts,
            Some((&mut self.touching, near)),
        );
        for _ in 1..p.collision_iterations {
            solve_self_collisions(
                &mut self.x,
                &self.touching,
                p.collision_distance,
                p.table_offset,
                &mut self.contacts,
                None,
            );
        }
    }
}

dispatched!(
    /// Rebuilds the self-collision pair list when needed, see
    /// [`ClothSim::maintain_pairs_body`].
    pub(super) fn maintain_pairs(sim: &mut ClothSim, lo: f32x4, hi: f32x4) => ClothSim::maintain_pairs_body
);

/// One self-collision contact of a substep, for the velocity-level friction.
#[derive(Debug, Clone, Copy)]
pub(super) struct Contact {
    i: u32,
    j: u32,
    /// Lane 3 is 0, so the normal combines with `[f32; 4]` velocities as a SIMD vector.
    normal: [f32; 4],
    depth: f32,
    /// The particles' inverse masses (they do not change within a substep), so the velocity
    /// response need not load the positions.
    w: [f32; 2],
}

dispatched!(
    /// Pushes apart pairs closer than `dist` and records each contact (a pair pushed in several
    /// passes is recorded once a pass: friction's limit grows with the total push, as Coulomb's
    /// does with the normal impulse).
    ///
    /// A particle resting on the table (at most 10 µm above `table_z`) that the push would press
    /// down takes none of it: its partner moves the whole way. Splitting the push let the table
    /// undo half of it every substep, and a crumpled towel kept pairs 2.3 mm apart at 5 mm.
    ///
    /// Pairs go in groups of four: their squared distances are computed in SIMD lanes, and pairs
    /// before the first one closer than `dist` change no position, so only their near ones are
    /// recorded; the rest of the group is done pair by pair. Both paths give the bits of the
    /// pair-by-pair pass.
    fn solve_self_collisions(
        x: &mut [[f32; 4]],
        pairs: &[[u32; 2]],
        dist: f32,
        table_z: f32,
        contacts: &mut Vec<Contact>,
        near: Option<(&mut Vec<[u32; 2]>, f32)>
    ) => solve_self_collisions_body
);

/// [`solve_self_collisions`]'s body.
#[inline(always)]
fn solve_self_collisions_body(
    x: &mut [[f32; 4]],
    pairs: &[[u32; 2]],
    dist: f32,
    table_z: f32,
    contacts: &mut Vec<Contact>,
    near: Option<(&mut Vec<[u32; 2]>, f32)>,
) {
    // One copy of the pass with the recording, one without (the later passes').
    match near {
        Some((list, r2)) => {
            list.clear();
            collision_pass::<true>(x, pairs, dist, table_z, contacts, Some(list), r2)
        }
        None => collision_pass::<false>(x, pairs, dist, table_z, contacts, None, f32::NEG_INFINITY),
    }
}

/// [`solve_self_collisions`], recording the near pairs into `list` when `RECORD`.
#[inline(always)]
fn collision_pass<const RECORD: bool>(
    x: &mut [[f32; 4]],
    pairs: &[[u32; 2]],
    dist: f32,
    table_z: f32,
    contacts: &mut Vec<Contact>,
    mut list: Option<&mut Vec<[u32; 2]>>,
    r2: f32,
) {
    let resting = table_z + 1e-5;
    let mut record = |pair: [u32; 2]| {
        if RECORD && let Some(list) = list.as_mut() {
            list.push(pair);
        }
    };
    let dist2 = dist * dist;
    let (groups, remainder) = pairs.as_chunks::<4>();
    for group in groups {
        let load = |k: usize, e: usize| f32x4::from(x[group[k][e] as usize]);
        let [xi, yi, zi, wi] = f32x4::transpose([load(0, 0), load(1, 0), load(2, 0), load(3, 0)]);
        let [xj, yj, zj, wj] = f32x4::transpose([load(0, 1), load(1, 1), load(2, 1), load(3, 1)]);
        let (dx, dy, dz) = (xi - xj, yi - yj, zi - zj);
        let d2 = dx * dx + dy * dy + dz * dz;
        let free = (wi + wj).simd_ne(f32x4::ZERO);
        let touching = free & d2.simd_lt(f32x4::splat(dist2)) & d2.simd_ge(f32x4::splat(1e-18));
        // The pairs before the first touching one move nothing, so their lanes stand; from
        // it on, pair by pair (a push moves particles the later pairs may share).
        let first = touching.to_bitmask().trailing_zeros() as usize;
        let before = (1u32 << first.min(4)) - 1;
        let mut near =
            if RECORD { (free & d2.simd_lt(f32x4::splat(r2))).to_bitmask() & before } else { 0 };
        while near != 0 {
            record(group[near.trailing_zeros() as usize]);
            near &= near - 1;
        }
        for &[i, j] in group.iter().skip(first) {
            if collide_pair(x, i, j, dist, resting, contacts) < r2 {
                record([i, j]);
            }
        }
    }
    for &[i, j] in remainder {
        if collide_pair(x, i, j, dist, resting, contacts) < r2 {
            record([i, j]);
        }
    }
}

/// One pair of [`solve_self_collisions`]; returns the squared distance before the push
/// (infinite when both particles are kinematic).
#[inline(always)]
fn collide_pair(
    x: &mut [[f32; 4]],
    i: u32,
    j: u32,
    dist: f32,
    resting: f32,
    contacts: &mut Vec<Contact>,
) -> f32 {
    let (iu, ju) = (i as usize, j as usize);
    let (pi, pj) = (x[iu], x[ju]);
    if pi[3] + pj[3] == 0.0 {
        return f32::INFINITY;
    }
    let dv = f32x4::from(pi) - f32x4::from(pj);
    let d2 = norm_sq4(dv);
    if d2 >= dist * dist || d2 < 1e-18 {
        return d2;
    }
    let d = dv.to_array();
    let len = d2.sqrt();
    let n = [d[0] / len, d[1] / len, d[2] / len];
    let depth = dist - len;
    let wi = if n[2] < 0.0 && pi[2] <= resting { 0.0 } else { pi[3] };
    let wj = if n[2] > 0.0 && pj[2] <= resting { 0.0 } else { pj[3] };
    let w = wi + wj;
    if w == 0.0 {
        return d2;
    }
    let (si, sj) = (depth * wi / w, depth * wj / w);
    // Whole vectors (lane 3: w ± 0 · s = w, s being finite), not three scalar stores: the
    // next pair of the same particle, often the very next one, loads it as a vector, and a
    // load the stores cannot forward to stalls.
    let n4 = f32x4::from([n[0], n[1], n[2], 0.0]);
    x[iu] = (f32x4::from(pi) + n4 * f32x4::splat(si)).into();
    x[ju] = (f32x4::from(pj) - n4 * f32x4::splat(sj)).into();
    contacts.push(Contact { i, j, normal: n4.into(), depth, w: [pi[3], pj[3]] });
    d2
}

/// Velocity response of the substep's contacts: no separating normal velocity (inelastic), and
/// Coulomb friction (Macklin et al. 2019): the relative tangential velocity shrinks by at most
/// `mu × (normal push / h)`. Both only ever remove relative motion, so they cannot add energy
/// (position-level friction here made resting folds jitter at 0.1 m/s).
pub(super) fn apply_contact_velocities(v: &mut [[f32; 4]], contacts: &[Contact], mu: f32, h: f32) {
    // One velocity per SIMD vector; every lane does the scalar operations in the same order.
    for c in contacts {
        let (i, j) = (c.i as usize, c.j as usize);
        let [wi, wj] = c.w;
        let w = wi + wj;
        if w == 0.0 {
            continue;
        }
        let n = f32x4::from(c.normal);
        let (mut vi, mut vj) = (f32x4::from(v[i]), f32x4::from(v[j]));
        let dv = vi - vj;
        let vn = {
            let s = (dv * n).to_array();
            s[0] + s[1] + s[2]
        };
        if vn > 0.0 {
            // Cloth does not bounce: the push that resolved the contact moved the pair apart,
            // and keeping that as a separating velocity made stacked layers jitter at 0.1 m/s.
            let ng = n * f32x4::splat(vn / w);
            vi -= ng * f32x4::splat(wi);
            vj += ng * f32x4::splat(wj);
        }
        let t = dv - f32x4::splat(vn) * n;
        let vt = norm_sq4(t).sqrt();
        if !(vt < 1e-12 || mu == 0.0) {
            let tf = t * f32x4::splat((mu * c.depth / (h * vt)).min(1.0) / w);
            vi -= tf * f32x4::splat(wi);
            vj += tf * f32x4::splat(wj);
        }
        v[i] = vi.into();
        v[j] = vj.into();
    }
}

/// Keeps the free particles of `xv` at or above `z0`, with static and dynamic friction on the
/// contact (`pv`: their positions at the start of the substep); `None` when none of them
/// touches the table (no division or square root then).
#[inline(always)]
pub(super) fn table_contact<L: ParticleLanes>(
    lanes: L,
    xv: L::V,
    pv: L::V,
    (z0, mu_s, mu_k): (L::S, L::S, L::S),
) -> Option<L::V> {
    let z = lanes.lane::<2>(xv);
    // Kinematic (w = 0) or above the table: untouched (NaN counts as touching, as `!(z >= z0)`).
    let active = !lanes.eq(lanes.lane::<3>(xv), lanes.splat(0.0)) & !lanes.ge(z, z0);
    if !lanes.any(active) {
        return None;
    }
    let pen = z0 - z;
    let d = xv - pv;
    let sq = d * d;
    let lt = lanes.sqrt(lanes.lane::<0>(sq) + lanes.lane::<1>(sq));
    let stick = lanes.le(lt, mu_s * pen);
    let slide = active & !stick;
    let mut nx = lanes.select_xy(active & stick, pv, xv);
    if !lanes.skips(slide) {
        let f = lanes.min_one(mu_k * pen / lt);
        nx = lanes.select_xy(slide, xv - lanes.scale(d, f), nx);
    }
    Some(lanes.select_z(active, z0, nx))
}
