//! Distance constraints (stretch, shear, bending) and the long-range attachments: the
//! constraints of the grid, their graph colouring, and one XPBD projection of them in SIMD
//! lanes.

use wide::f32x4;

use super::{ClothSim, norm_sq};
use crate::ClothMesh;
use clothcorr_io::dispatched;

/// One distance constraint: particles `a` and `b` kept `rest` metres apart.
#[derive(Debug, Clone, Copy)]
struct Distance {
    a: u32,
    b: u32,
    rest: f32,
}

/// The grid's stretch (4-neighbours), shear (both cell diagonals) and bending (i±2 along rows
/// and columns) constraints, each set coloured.
pub(super) fn grid_constraints(mesh: &ClothMesh) -> [ConstraintSet; 3] {
    let n = mesh.len();
    let (rows, cols) = (mesh.rows, mesh.cols);
    let rest = |a: usize, b: usize, di: usize, dj: usize| Distance {
        a: a as u32,
        b: b as u32,
        // Rest lengths come from the grid, not from `state`: a crumpled state keeps its towel.
        rest: mesh.spacing * ((di * di + dj * dj) as f32).sqrt(),
    };
    let (mut stretch, mut shear, mut bend) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..rows {
        for j in 0..cols {
            let k = i * cols + j;
            if j + 1 < cols {
                stretch.push(rest(k, k + 1, 0, 1));
            }
            if i + 1 < rows {
                stretch.push(rest(k, k + cols, 1, 0));
            }
            if i + 1 < rows && j + 1 < cols {
                shear.push(rest(k, k + cols + 1, 1, 1));
                shear.push(rest(k + 1, k + cols, 1, 1));
            }
            if j + 2 < cols {
                bend.push(rest(k, k + 2, 0, 2));
            }
            if i + 2 < rows {
                bend.push(rest(k, k + 2 * cols, 2, 0));
            }
        }
    }
    [ConstraintSet::new(stretch, n), ConstraintSet::new(shear, n), ConstraintSet::new(bend, n)]
}

impl ClothSim {
    /// One XPBD projection of the distance constraints (bending only when `bend_h` gives its
    /// step length), then the long-range attachments.
    #[inline(always)]
    pub(super) fn project_constraints(&mut self, h: f32, bend_h: Option<f32>) {
        // Constraints: with one projection per substep λ starts at 0, so Δλ = −C / (w + α/h²).
        let inv_h2 = 1.0 / (h * h);
        let p = &self.params;
        for _ in 0..p.stretch_iterations.max(1) {
            self.stretch.project(&mut self.x, p.stretch_compliance * inv_h2);
        }
        self.shear.project(&mut self.x, p.shear_compliance * inv_h2);
        if let Some(hb) = bend_h {
            self.bend.project(&mut self.x, p.bend_compliance / (hb * hb));
        }
        if p.long_range_attachments {
            for picker in &self.pickers {
                if let Some(a) = picker.anchor {
                    solve_long_range(
                        &mut self.x,
                        a,
                        &picker.anchor_rest2,
                        p.table_offset + p.attachment_min_height,
                    );
                }
            }
        }
    }
}

dispatched!(
    /// [`ConstraintSet::project`].
    fn project_set(set: &ConstraintSet, x: &mut [[f32; 4]], alpha: f32)
        => ConstraintSet::project_body
);

/// Distance constraints ordered by a greedy graph colouring: within one colour no two
/// constraints share a particle, so a colour can be projected in any order, and in SIMD lanes,
/// with the result of a sequential Gauss–Seidel sweep over it.
///
/// Most of a colour of the grid's constraints falls into runs of four with one offset `b − a`
/// and one rest length whose first ends follow a fixed pattern ([`RUN_PATTERNS`]): a run reads
/// one window of particles, with no index loads and one bounds check. The rest go four at a
/// time through index lists.
#[derive(Debug, Clone, Default)]
pub(super) struct ConstraintSet {
    /// Per colour, in colour order: its runs, then the constraints outside runs.
    colours: Vec<(Vec<Run>, Vec<Distance>)>,
}

/// Four constraints `(a0 + p, a0 + p + off)` for `p` in `RUN_PATTERNS[pattern]`.
#[derive(Debug, Clone, Copy)]
struct Run {
    a0: u32,
    off: u32,
    pattern: u8,
    rest: f32,
}

/// First-end offsets of a run: contiguous (rows of vertical and diagonal constraints),
/// every second particle (alternating horizontal ones) and pairs of two (bending along rows).
const RUN_PATTERNS: [[usize; LANES]; 3] = [[0, 1, 2, 3], [0, 2, 4, 6], [0, 1, 4, 5]];

impl ConstraintSet {
    fn new(cons: Vec<Distance>, n_particles: usize) -> Self {
        // Bit c of used[p]: colour c already touches particle p.
        let mut used = vec![0u64; n_particles];
        let mut keyed: Vec<(u32, usize, Distance)> = Vec::with_capacity(cons.len());
        for (k, c) in cons.iter().enumerate() {
            let taken = used[c.a as usize] | used[c.b as usize];
            let colour = (!taken).trailing_zeros();
            assert!(colour < 64, "grid constraints need far fewer than 64 colours");
            used[c.a as usize] |= 1 << colour;
            used[c.b as usize] |= 1 << colour;
            keyed.push((colour, k, *c));
        }
        keyed.sort_by_key(|&(colour, k, _)| (colour, k));
        let mut colour_ends = Vec::new();
        for (k, w) in keyed.windows(2).enumerate() {
            if w[0].0 != w[1].0 {
                colour_ends.push(k + 1);
            }
        }
        colour_ends.push(keyed.len());
        let cons: Vec<Distance> = keyed.into_iter().map(|(_, _, c)| c).collect();
        let mut colours = Vec::new();
        let mut start = 0;
        for &end in &colour_ends {
            let (mut runs, others) = find_runs(&cons[start..end], n_particles);
            // By pattern, so `project` takes each pattern's runs in one loop: the constraints
            // of a colour share no particle, so their order does not change the result.
            runs.sort_by_key(|r| r.pattern);
            colours.push((runs, others));
            start = end;
        }
        Self { colours }
    }

    /// The constraints of each colour as (a, b, rest), runs expanded.
    #[cfg(test)]
    fn colour_constraints(&self) -> Vec<Vec<(u32, u32, f32)>> {
        self.colours
            .iter()
            .map(|(runs, others)| {
                let mut all: Vec<_> = others.iter().map(|c| (c.a, c.b, c.rest)).collect();
                for r in runs {
                    for &p in &RUN_PATTERNS[r.pattern as usize] {
                        all.push((r.a0 + p as u32, r.a0 + p as u32 + r.off, r.rest));
                    }
                }
                all
            })
            .collect()
    }

    /// One XPBD projection of every constraint with scaled compliance `alpha` (α / h²).
    fn project(&self, x: &mut [[f32; 4]], alpha: f32) {
        project_set(self, x, alpha);
    }

    /// [`project_set`]'s body.
    #[inline(always)]
    fn project_body(&self, x: &mut [[f32; 4]], alpha: f32) {
        for (runs, others) in &self.colours {
            // The runs are sorted by pattern: one loop per pattern, with it a constant.
            let n0 = runs.partition_point(|r| r.pattern == 0);
            let n1 = n0 + runs[n0..].partition_point(|r| r.pattern == 1);
            let run = |x: &mut [[f32; 4]], r: &Run, pattern| {
                project_run(x, r.a0 as usize, r.off as usize, r.rest, alpha, pattern)
            };
            for r in &runs[..n0] {
                run(x, r, RUN_PATTERNS[0]);
            }
            for r in &runs[n0..n1] {
                run(x, r, RUN_PATTERNS[1]);
            }
            for r in &runs[n1..] {
                run(x, r, RUN_PATTERNS[2]);
            }
            let (chunks, remainder) = others.as_chunks::<LANES>();
            for chunk in chunks {
                project_lanes(x, chunk, alpha);
            }
            for c in remainder {
                project_one(x, c, alpha);
            }
        }
    }
}

/// Splits one colour into runs (greedily, lowest first end first) and the constraints left.
fn find_runs(colour: &[Distance], n_particles: usize) -> (Vec<Run>, Vec<Distance>) {
    // (offset, rest bits) → first ends, ascending.
    let mut groups: std::collections::BTreeMap<(u32, u32), Vec<u32>> = Default::default();
    for c in colour {
        if c.b > c.a {
            groups.entry((c.b - c.a, c.rest.to_bits())).or_default().push(c.a);
        }
    }
    // Per particle: 1 while it is a first end of the group not yet in a run, 2 once in a run.
    let mut state = vec![0u8; n_particles];
    let mut runs = Vec::new();
    let mut in_run: Vec<(u32, u32)> = Vec::new();
    for (&(off, rest_bits), firsts) in &mut groups {
        firsts.sort_unstable();
        for &a in firsts.iter() {
            state[a as usize] = 1;
        }
        for &a0 in firsts.iter() {
            let fits =
                |p: &[usize; LANES]| p.iter().all(|&o| state.get(a0 as usize + o) == Some(&1));
            if let Some(k) = RUN_PATTERNS.iter().position(fits) {
                for &o in &RUN_PATTERNS[k] {
                    state[a0 as usize + o] = 2;
                }
                runs.push(Run { a0, off, pattern: k as u8, rest: f32::from_bits(rest_bits) });
            }
        }
        for &a in firsts.iter() {
            if state[a as usize] == 2 {
                in_run.push((a, off));
            }
            state[a as usize] = 0;
        }
    }
    in_run.sort_unstable();
    let others = colour
        .iter()
        .filter(|c| !(c.b > c.a && in_run.binary_search(&(c.a, c.b - c.a)).is_ok()))
        .copied()
        .collect();
    (runs, others)
}

/// Constraints projected together, one per SIMD lane.
const LANES: usize = 4;

/// The corrections of `LANES` independent constraints between the ends `pa` and `pb` (a
/// particle's `[x, y, z, w]` as one SIMD vector): transposed into lanes, lane-wise branch-free
/// arithmetic, transposed back. Every lane does the scalar operations of
/// [`project_one`] in the same order, so the bits are the same. Returns the new ends.
#[inline(always)]
fn project_four(
    pa: [f32x4; LANES],
    pb: [f32x4; LANES],
    rest: f32x4,
    alpha: f32,
) -> ([f32x4; LANES], [f32x4; LANES]) {
    let [ax, ay, az, wa] = f32x4::transpose(pa);
    let [bx, by, bz, wb] = f32x4::transpose(pb);
    let (dx, dy, dz) = (bx - ax, by - ay, bz - az);
    let len = (dx * dx + dy * dy + dz * dz).sqrt();
    let w = wa + wb;
    let denom = (w + f32x4::splat(alpha)) * len;
    // Both ends kinematic or coincident particles: no defined correction.
    let ok = denom.simd_gt(f32x4::splat(1e-12)) & w.simd_gt(f32x4::ZERO);
    let s = (len - rest) / ok.select(denom, f32x4::ONE);
    let s = ok.select(s, f32x4::ZERO);
    let (sa, sb) = (s * wa, s * wb);
    // The corrections in lanes, then transposed back with each end's inverse mass unchanged.
    let na = f32x4::transpose([ax + sa * dx, ay + sa * dy, az + sa * dz, wa]);
    let nb = f32x4::transpose([bx - sb * dx, by - sb * dy, bz - sb * dz, wb]);
    (na, nb)
}

/// Projects `LANES` independent constraints given by index.
// Always inlined, so it is compiled inside each `dispatched!` version of the projection (as
// a plain `#[inline]` function it stayed out of line there, compiled for the baseline).
#[inline(always)]
fn project_lanes(x: &mut [[f32; 4]], cons: &[Distance; LANES], alpha: f32) {
    let pa: [f32x4; LANES] = std::array::from_fn(|l| f32x4::from(x[cons[l].a as usize]));
    let pb: [f32x4; LANES] = std::array::from_fn(|l| f32x4::from(x[cons[l].b as usize]));
    let rest = f32x4::from(std::array::from_fn::<f32, LANES, _>(|l| cons[l].rest));
    let (na, nb) = project_four(pa, pb, rest, alpha);
    for l in 0..LANES {
        x[cons[l].a as usize] = na[l].into();
        x[cons[l].b as usize] = nb[l].into();
    }
}

/// Projects one [`Run`]: the constraints `(a0 + p, a0 + p + off)` for `p` in `pattern`, all
/// inside one window of `x` (one bounds check; `pattern` is a constant after inlining).
#[inline(always)]
fn project_run(
    x: &mut [[f32; 4]],
    a0: usize,
    off: usize,
    rest: f32,
    alpha: f32,
    pattern: [usize; LANES],
) {
    let span = pattern[LANES - 1] + 1;
    let window = &mut x[a0..a0 + off + span];
    let pa = pattern.map(|p| f32x4::from(window[p]));
    let pb = pattern.map(|p| f32x4::from(window[off + p]));
    let (na, nb) = project_four(pa, pb, f32x4::splat(rest), alpha);
    for l in 0..LANES {
        window[pattern[l]] = na[l].into();
        window[off + pattern[l]] = nb[l].into();
    }
}

#[inline]
fn project_one(x: &mut [[f32; 4]], c: &Distance, alpha: f32) {
    let (a, b) = (c.a as usize, c.b as usize);
    let (pa, pb) = (x[a], x[b]);
    let w = pa[3] + pb[3];
    let d = [pb[0] - pa[0], pb[1] - pa[1], pb[2] - pa[2]];
    let len = norm_sq(d).sqrt();
    let denom = (w + alpha) * len;
    if denom <= 1e-12 || w == 0.0 {
        return;
    }
    let s = (len - c.rest) / denom;
    let (sa, sb) = (s * pa[3], s * pb[3]);
    for k in 0..3 {
        x[a][k] += sa * d[k];
        x[b][k] -= sb * d[k];
    }
}

/// Long-range attachments: a free particle may be no farther from the anchor than their rest
/// (grid) distance, which on a flat rest sheet is also the geodesic distance. Only particles
/// above `min_z` are tethered: one lying on the table is held by friction, and tethering it
/// would drag the whole towel towards a lifted corner regardless of friction.
/// `rest2[i]`: particle `i`'s squared rest distance from the anchor.
fn solve_long_range(x: &mut [[f32; 4]], anchor: u32, rest2: &[f32], min_z: f32) {
    let xa = x[anchor as usize];
    for (xi, &rest2) in x.iter_mut().zip(rest2) {
        if xi[3] == 0.0 || xi[2] <= min_z {
            continue;
        }
        let d = [xi[0] - xa[0], xi[1] - xa[1], xi[2] - xa[2]];
        let d2 = norm_sq(d);
        if d2 > rest2 {
            let f = (rest2 / d2).sqrt();
            xi[0] = xa[0] + d[0] * f;
            xi[1] = xa[1] + d[1] * f;
            xi[2] = xa[2] + d[2] * f;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{SimParams, TowelParams};

    #[test]
    fn constraint_counts() {
        let sim = ClothSim::flat(
            &TowelParams { rows: 5, cols: 4, ..TowelParams::default() },
            SimParams::default(),
        )
        .unwrap();
        let count =
            |set: &ConstraintSet| -> usize { set.colour_constraints().iter().map(Vec::len).sum() };
        assert_eq!(count(&sim.stretch), 5 * 3 + 4 * 4);
        assert_eq!(count(&sim.shear), 2 * 4 * 3);
        assert_eq!(count(&sim.bend), 5 * 2 + 3 * 4);
        // Within a colour no two constraints share a particle.
        for set in [&sim.stretch, &sim.shear, &sim.bend] {
            for colour in set.colour_constraints() {
                let mut seen = std::collections::HashSet::new();
                for (a, b, _) in colour {
                    assert!(seen.insert(a) && seen.insert(b));
                }
            }
        }
    }

    #[test]
    fn runs_hold_the_same_constraints() {
        // The default towel: most constraints fall into runs, and the runs and the rest hold
        // exactly the constraints of the grid, each once, with its rest length.
        let sim = ClothSim::flat(&TowelParams::default(), SimParams::default()).unwrap();
        let (cols, h) = (48u32, 0.00625f32);
        for (set, offsets) in [
            (&sim.stretch, vec![(1, h), (cols, h)]),
            (&sim.shear, vec![(cols + 1, h * 2f32.sqrt()), (cols - 1, h * 2f32.sqrt())]),
            (&sim.bend, vec![(2, 2.0 * h), (2 * cols, 2.0 * h)]),
        ] {
            let mut all: Vec<(u32, u32)> = Vec::new();
            for colour in set.colour_constraints() {
                for (a, b, rest) in colour {
                    let want = offsets.iter().find(|o| o.0 == b - a).unwrap().1;
                    assert!((rest - want).abs() < 1e-7);
                    all.push((a, b));
                }
            }
            let n = all.len();
            all.sort_unstable();
            all.dedup();
            assert_eq!(all.len(), n, "a constraint appears twice");
            let in_runs: usize = set.colours.iter().map(|(r, _)| 4 * r.len()).sum();
            assert!(in_runs * 10 > n * 7, "{in_runs} of {n} constraints in runs");
        }
    }
}
