//! The XPBD solver: small steps (Macklin et al. 2019), one Gauss–Seidel pass of every constraint
//! per substep, then self-collision, table contact and the velocity update.
//!
//! Layout: positions and inverse masses share one `[f32; 4]` per particle (a constraint touches
//! one cache line per particle); constraints are sorted by particle index for locality.

use nalgebra::{Point3, Vector3};
use wide::f32x4;

use crate::collision::CellGrid;
use crate::{ClothMesh, ClothState, PARTICLE_RADIUS, SimError, SimParams, TowelParams};
use clothcorr_io::dispatched;

/// Number of pickers (robot arms) a simulation has.
pub const MAX_PICKERS: usize = 2;

#[derive(Debug, Clone, Copy)]
struct Distance {
    a: u32,
    b: u32,
    rest: f32,
}

#[derive(Debug, Clone, Default)]
struct Picker {
    position: Point3<f32>,
    /// Where the picker will be at the end of the next step.
    target: Point3<f32>,
    /// Grasped particles with their offset from the picker at the grasp.
    grasped: Vec<(u32, [f32; 3])>,
    /// The grasped particle the long-range attachments hang from.
    anchor: Option<u32>,
    /// Squared rest distance of every particle from `anchor` (filled when it is set): the
    /// attachments need it every substep, and two divisions per particle cost more than the
    /// rest of their work.
    anchor_rest2: Vec<f32>,
}

/// Counters of the work done, for benchmarks.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SimCounters {
    pub steps: u64,
    pub substeps: u64,
    pub pair_list_rebuilds: u64,
}

/// A towel on a table with two pickers: build it from a mesh, parameters and a state, then
/// [`step`](Self::step) it or run [`pick_place`](Self::pick_place) actions.
#[derive(Debug, Clone)]
pub struct ClothSim {
    pub(crate) mesh: ClothMesh,
    pub(crate) params: SimParams,
    /// Position (m) and inverse mass (1/kg; 0 while grasped) per particle.
    pub(crate) x: Vec<[f32; 4]>,
    /// Positions at the start of the substep (lane 3: the inverse mass, unused).
    prev: Vec<[f32; 4]>,
    /// Velocities, m/s (lane 3: 0, so a particle's `[f32; 4]`s combine as SIMD vectors).
    pub(crate) v: Vec<[f32; 4]>,
    inv_mass: f32,
    stretch: ConstraintSet,
    shear: ConstraintSet,
    bend: ConstraintSet,
    pickers: [Picker; MAX_PICKERS],
    grid: CellGrid,
    pairs: Vec<[u32; 2]>,
    /// (row, column) of each particle in the rest grid.
    grid_rc: Vec<[u16; 2]>,
    contacts: Vec<Contact>,
    /// The pairs the first collision pass of a substep found touching or nearly so; later
    /// passes revisit only these.
    touching: Vec<[u32; 2]>,
    x_at_build: Vec<[f32; 4]>,
    pairs_valid: bool,
    max_speed_sq: f32,
    counters: SimCounters,
}

impl ClothSim {
    /// A simulation of `mesh` in `state` with the given total mass (kg).
    pub fn new(
        mesh: ClothMesh,
        mass: f32,
        params: SimParams,
        state: &ClothState,
    ) -> Result<Self, SimError> {
        params.validate()?;
        state.validate(&mesh)?;
        if !(mass.is_finite() && mass > 0.0) {
            return Err(SimError::InvalidParam {
                name: "mass",
                value: mass as f64,
                hint: "pass a positive total mass in kg",
            });
        }
        let n = mesh.len();
        let inv_mass = n as f32 / mass;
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
        let (stretch, shear, bend) = (
            ConstraintSet::new(stretch, n),
            ConstraintSet::new(shear, n),
            ConstraintSet::new(bend, n),
        );
        let mut sim = Self {
            mesh,
            params,
            x: Vec::new(),
            prev: Vec::new(),
            v: Vec::new(),
            inv_mass,
            stretch,
            shear,
            bend,
            pickers: Default::default(),
            grid: CellGrid::default(),
            pairs: Vec::new(),
            grid_rc: (0..n).map(|k| [(k / cols) as u16, (k % cols) as u16]).collect(),
            contacts: Vec::new(),
            touching: Vec::new(),
            x_at_build: Vec::new(),
            pairs_valid: false,
            max_speed_sq: 0.0,
            counters: SimCounters::default(),
        };
        sim.set_state(state)?;
        Ok(sim)
    }

    /// The flat towel of `towel` resting on the table, centred at the origin.
    pub fn flat(towel: &TowelParams, params: SimParams) -> Result<Self, SimError> {
        let mesh = towel.mesh()?;
        let state = ClothState::flat(&mesh, params.table_offset);
        Self::new(mesh, towel.mass, params, &state)
    }

    /// Replaces the particle state; releases both pickers.
    pub fn set_state(&mut self, state: &ClothState) -> Result<(), SimError> {
        state.validate(&self.mesh)?;
        for k in 0..MAX_PICKERS {
            self.pickers[k].grasped.clear();
            self.pickers[k].anchor = None;
            self.pickers[k].anchor_rest2.clear();
        }
        let w = self.inv_mass;
        self.x = state.positions.iter().map(|p| [p.x, p.y, p.z, w]).collect();
        self.prev = self.x.clone();
        self.v = state.velocities.iter().map(|v| [v.x, v.y, v.z, 0.0]).collect();
        self.max_speed_sq = self.v.iter().map(|&v| norm_sq4(v.into())).fold(0.0, f32::max);
        self.pairs_valid = false;
        Ok(())
    }

    /// The current positions and velocities.
    pub fn state(&self) -> ClothState {
        ClothState {
            positions: self.x.iter().map(|p| Point3::new(p[0], p[1], p[2])).collect(),
            velocities: self.v.iter().map(|v| Vector3::new(v[0], v[1], v[2])).collect(),
        }
    }

    pub fn mesh(&self) -> &ClothMesh {
        &self.mesh
    }

    pub fn params(&self) -> &SimParams {
        &self.params
    }

    /// The radius of a particle, m ([`PARTICLE_RADIUS`]).
    pub fn particle_radius(&self) -> f32 {
        PARTICLE_RADIUS
    }

    /// Work counters since construction.
    pub fn counters(&self) -> SimCounters {
        self.counters
    }

    /// The fastest particle's speed after the last step, m/s.
    pub fn max_speed(&self) -> f32 {
        self.max_speed_sq.sqrt()
    }

    /// Whether every particle is slower than the sleep speed.
    pub fn is_asleep(&self) -> bool {
        self.max_speed_sq < self.params.sleep_speed * self.params.sleep_speed
    }

    fn check_picker(index: usize) -> Result<(), SimError> {
        if index >= MAX_PICKERS {
            return Err(SimError::NoSuchPicker { index });
        }
        Ok(())
    }

    fn check_point(what: &str, p: &Point3<f32>) -> Result<(), SimError> {
        if !p.coords.iter().all(|c| c.is_finite()) {
            return Err(SimError::NotFinite { what: what.to_owned(), value: [p.x, p.y, p.z] });
        }
        Ok(())
    }

    /// Where picker `index` is now.
    pub fn picker_position(&self, index: usize) -> Result<Point3<f32>, SimError> {
        Self::check_picker(index)?;
        Ok(self.pickers[index].position)
    }

    /// Puts picker `index` at `position` at once (grasped particles jump with it). Use
    /// [`move_picker`](Self::move_picker) to move a loaded picker.
    pub fn set_picker_position(
        &mut self,
        index: usize,
        position: Point3<f32>,
    ) -> Result<(), SimError> {
        Self::check_picker(index)?;
        Self::check_point("picker position", &position)?;
        let picker = &mut self.pickers[index];
        picker.position = position;
        picker.target = position;
        for &(i, off) in &picker.grasped {
            let p = &mut self.x[i as usize];
            p[0] = position.x + off[0];
            p[1] = position.y + off[1];
            p[2] = position.z + off[2];
        }
        self.pairs_valid = false;
        Ok(())
    }

    /// Makes picker `index` travel in a straight line to `target` during the next step.
    pub fn move_picker(&mut self, index: usize, target: Point3<f32>) -> Result<(), SimError> {
        Self::check_picker(index)?;
        Self::check_point("picker target", &target)?;
        self.pickers[index].target = target;
        Ok(())
    }

    /// Grasps with picker `index`: the nearest free particle within
    /// `picker_radius + PARTICLE_RADIUS` (all of them with `grasp_all_in_reach`) becomes
    /// kinematic and follows the picker. Returns how many particles it holds.
    pub fn grasp(&mut self, index: usize) -> Result<usize, SimError> {
        Self::check_picker(index)?;
        let reach2 = (self.params.picker_radius + PARTICLE_RADIUS).powi(2);
        let p = self.pickers[index].position;
        let dist2 = |xi: &[f32; 4]| norm_sq([xi[0] - p.x, xi[1] - p.y, xi[2] - p.z]);
        let in_reach = |xi: &[f32; 4]| xi[3] > 0.0 && dist2(xi) <= reach2;
        let chosen: Vec<usize> = if self.params.grasp_all_in_reach {
            (0..self.x.len()).filter(|&i| in_reach(&self.x[i])).collect()
        } else {
            // Ties go to the lower index, so the choice is deterministic.
            (0..self.x.len())
                .filter(|&i| in_reach(&self.x[i]))
                .min_by(|&a, &b| dist2(&self.x[a]).total_cmp(&dist2(&self.x[b])))
                .into_iter()
                .collect()
        };
        // The nearest grasped particle anchors the long-range attachments.
        let mut by_distance = chosen.clone();
        by_distance.sort_by(|&a, &b| dist2(&self.x[a]).total_cmp(&dist2(&self.x[b])));
        self.grasp_particles(index, &by_distance)?;
        Ok(self.pickers[index].grasped.len())
    }

    /// Grasps exactly the given particles with picker `index` (they keep their offset from it).
    pub fn grasp_particles(&mut self, index: usize, particles: &[usize]) -> Result<(), SimError> {
        Self::check_picker(index)?;
        let p = self.pickers[index].position;
        for &i in particles {
            let Some(xi) = self.x.get_mut(i) else {
                return Err(SimError::NoSuchParticle { index: i, count: self.mesh.len() });
            };
            if xi[3] == 0.0 {
                continue;
            }
            xi[3] = 0.0;
            self.v[i] = [0.0; 4];
            let off = [xi[0] - p.x, xi[1] - p.y, xi[2] - p.z];
            self.pickers[index].grasped.push((i as u32, off));
            self.pickers[index].anchor.get_or_insert(i as u32);
        }
        let picker = &mut self.pickers[index];
        if let Some(a) = picker.anchor
            && picker.anchor_rest2.is_empty()
        {
            let n = self.mesh.len();
            picker.anchor_rest2 =
                (0..n).map(|i| self.mesh.rest_distance_squared(i, a as usize)).collect();
        }
        Ok(())
    }

    /// Releases picker `index`: its particles get their mass back.
    pub fn release(&mut self, index: usize) -> Result<(), SimError> {
        Self::check_picker(index)?;
        for (i, _) in self.pickers[index].grasped.drain(..) {
            self.x[i as usize][3] = self.inv_mass;
        }
        self.pickers[index].anchor = None;
        self.pickers[index].anchor_rest2.clear();
        Ok(())
    }

    /// The particles picker `index` holds.
    pub fn grasped(&self, index: usize) -> Result<Vec<usize>, SimError> {
        Self::check_picker(index)?;
        Ok(self.pickers[index].grasped.iter().map(|&(i, _)| i as usize).collect())
    }

    pub(crate) fn grasp_offsets(&self, index: usize) -> &[(u32, [f32; 3])] {
        &self.pickers[index].grasped
    }

    /// Advances the simulation by one step of `dt`, moving each picker to its target.
    pub fn step(&mut self) {
        let n = self.params.substeps;
        let h = self.params.substep_dt();
        let starts: [Point3<f32>; MAX_PICKERS] = std::array::from_fn(|k| self.pickers[k].position);
        let targets: [Point3<f32>; MAX_PICKERS] = std::array::from_fn(|k| self.pickers[k].target);
        // Bending, the softest set (a fraction 0.005 of its error per projection), is projected
        // every second substep with the XPBD compliance of a 2h step: the same stiffness for a
        // third less constraint work.
        let bend_every = if n.is_multiple_of(2) { 2 } else { 1 };
        for s in 0..n {
            let t = (s + 1) as f32 / n as f32;
            let now: [Point3<f32>; MAX_PICKERS] =
                std::array::from_fn(|k| starts[k] + (targets[k] - starts[k]) * t);
            let bend_h = (s % bend_every == bend_every - 1).then_some(h * bend_every as f32);
            substep(self, h, &now, bend_h);
        }
        for picker in &mut self.pickers {
            picker.position = picker.target;
        }
        // Only a step's end is observable (`max_speed`, `is_asleep`), so the substeps skip this.
        self.max_speed_sq = max_norm_sq(self.v.len(), |i| f32x4::from(self.v[i]));
        self.counters.steps += 1;
    }

    /// [`substep`]'s body.
    #[inline(always)]
    fn substep_body(
        &mut self,
        h: f32,
        pickers_now: &[Point3<f32>; MAX_PICKERS],
        bend_h: Option<f32>,
    ) {
        let p = &self.params;
        let gh = p.gravity * h;
        let vmax2 = p.max_speed * p.max_speed;
        // Predict.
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
        // ones' below (every particle is one or the other). Min / max over the same set, so
        // the same box as a pass of its own (up to the sign of a zero, which no test sees).
        let mut lo = f32x4::splat(f32::INFINITY);
        let mut hi = f32x4::splat(f32::NEG_INFINITY);
        let check = p.self_collision && self.pairs_valid;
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
        for (picker, now) in self.pickers.iter().zip(pickers_now) {
            for &(i, off) in &picker.grasped {
                let xi = &mut self.x[i as usize];
                xi[0] = now.x + off[0];
                xi[1] = now.y + off[1];
                xi[2] = now.z + off[2];
                if check {
                    let d = f32x4::from(*xi) - f32x4::from(self.x_at_build[i as usize]);
                    lo = lo.fast_min(d);
                    hi = hi.fast_max(d);
                }
            }
        }
        if p.self_collision {
            maintain_pairs(self, lo, hi);
        }
        // Constraints: with one projection per substep λ starts at 0, so Δλ = −C / (w + α/h²).
        let inv_h2 = 1.0 / (h * h);
        let p = &self.params;
        self.stretch.project(&mut self.x, p.stretch_compliance * inv_h2);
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
        if p.self_collision {
            self.contacts.clear();
            // Later passes revisit only the pairs the first found within NEAR_MARGIN of
            // touching: a pass over the
            // whole list (11 600 pairs on a folded towel, most of them a skin apart) cost three
            // times the constraint projection, and pushes rarely close a gap of a whole skin.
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
        // Table contact and the velocity update with damping, in one pass over the particles.
        // Lane 3: (w − w) · damp = 0, as `v` needs it.
        let damp = f32x4::splat((1.0 - p.damping * h) / h);
        let (z0, mu_s, mu_k) = (p.table_offset, p.table_static_friction, p.table_dynamic_friction);
        let mut done = 0;
        #[cfg(target_arch = "x86_64")]
        if wide {
            let damp = (1.0 - p.damping * h) / h;
            let (x, prev, v) = (&mut self.x, &self.prev, &mut self.v);
            // SAFETY: as for `predict` above.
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
        if p.self_collision {
            apply_contact_velocities(&mut self.v, &self.contacts, p.self_friction, h);
        }
        self.counters.substeps += 1;
    }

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
}

dispatched!(
    /// One substep of length `h`; bending is projected when `bend_h` gives its step length.
    fn substep(
        sim: &mut ClothSim,
        h: f32,
        pickers_now: &[Point3<f32>; MAX_PICKERS],
        bend_h: Option<f32>
    ) => ClothSim::substep_body
);

dispatched!(
    /// Rebuilds the self-collision pair list when needed, see
    /// [`ClothSim::maintain_pairs_body`].
    fn maintain_pairs(sim: &mut ClothSim, lo: f32x4, hi: f32x4) => ClothSim::maintain_pairs_body
);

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
struct ConstraintSet {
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

/// Pairs this much farther apart than the collision distance in a substep's first collision
/// pass are left out of its later passes, m. Revisiting only the touching pairs let a crumpled
/// towel keep a pair 2.7 mm apart: pushes close gaps of about a millimetre, rarely more.
const NEAR_MARGIN: f32 = 0.0015;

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

#[inline]
fn norm_sq(v: [f32; 3]) -> f32 {
    v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
}

/// The largest [`norm_sq4`] of `vector(i)` for `i` in `0..n` (0 when `n` = 0), four at a time:
/// lane-wise sums in the same order give the same bits, and one vector max per four particles
/// replaces a serial chain of scalar maxima. The values are finite squared norms (≥ +0).
// Always inlined: compiled inside `maintain_pairs`' `dispatched!` versions.
#[inline(always)]
fn max_norm_sq(n: usize, vector: impl Fn(usize) -> f32x4) -> f32 {
    let mut acc = f32x4::ZERO;
    let full = n - n % 4;
    for i in (0..full).step_by(4) {
        let [x, y, z, _] =
            f32x4::transpose([vector(i), vector(i + 1), vector(i + 2), vector(i + 3)]);
        acc = acc.fast_max(x * x + y * y + z * z);
    }
    let mut max = acc.to_array().into_iter().fold(0.0f32, f32::max);
    for i in full..n {
        max = max.max(norm_sq4(vector(i)));
    }
    max
}

/// Whether `isa` chose AVX-512 (and so `wide16`'s loops may run).
#[inline(always)]
fn avx512_here() -> bool {
    #[cfg(target_arch = "x86_64")]
    return clothcorr_io::isa::isa() == clothcorr_io::isa::Isa::Avx512;
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// [`norm_sq`] of lanes 0–2, summed in the same order (the same bits).
#[inline]
fn norm_sq4(v: f32x4) -> f32 {
    let s = (v * v).to_array();
    s[0] + s[1] + s[2]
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

/// One self-collision contact of a substep, for the velocity-level friction.
#[derive(Debug, Clone, Copy)]
struct Contact {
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
fn apply_contact_velocities(v: &mut [[f32; 4]], contacts: &[Contact], mu: f32, h: f32) {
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

/// Keeps a free particle at or above `z0`, with static and dynamic friction on the contact
/// (`pi`: its position at the start of the substep).
#[inline(always)]
fn table_contact(xi: &mut [f32; 4], pi: &[f32; 4], z0: f32, mu_s: f32, mu_k: f32) {
    if xi[3] == 0.0 || xi[2] >= z0 {
        return;
    }
    let pen = z0 - xi[2];
    xi[2] = z0;
    let (dx, dy) = (xi[0] - pi[0], xi[1] - pi[1]);
    let lt = (dx * dx + dy * dy).sqrt();
    if lt <= mu_s * pen {
        xi[0] = pi[0];
        xi[1] = pi[1];
    } else {
        let f = (mu_k * pen / lt).min(1.0);
        xi[0] -= dx * f;
        xi[1] -= dy * f;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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

    #[test]
    fn every_instruction_set_gives_the_same_bits() {
        // A corner fold of a small towel with self-collision, run with each version of the
        // dispatched functions (see `isa`), must give the baseline's bits. 15 x 17 = 255
        // particles: `wide16`'s loops leave three to the four-lane ones.
        for (rows, cols) in [(16, 16), (15, 17)] {
            fold_under_each_isa(TowelParams { rows, cols, ..TowelParams::default() });
        }
    }

    fn fold_under_each_isa(towel: TowelParams) {
        let fold = crate::PickPlace::one_arm(
            Point3::new(-0.045, -0.045, 0.0),
            Point3::new(0.045, 0.045, 0.0),
        );
        let run = |isa| {
            assert!(clothcorr_io::isa::force(isa));
            let mut sim = ClothSim::flat(&towel, SimParams::default()).unwrap();
            sim.pick_place(&fold).unwrap();
            let bits = |v: &[[f32; 4]]| v.iter().flatten().map(|c| c.to_bits()).collect::<Vec<_>>();
            (bits(&sim.x), bits(&sim.v), sim.counters())
        };
        let isas = clothcorr_io::isa::supported();
        let want = run(clothcorr_io::isa::Isa::Baseline);
        assert!(want.2.pair_list_rebuilds > 0, "the fold should exercise the pair list");
        for &isa in &isas[1..] {
            assert!(run(isa) == want, "{isa:?} differs from the baseline");
        }
        assert!(clothcorr_io::isa::force(*isas.last().unwrap()));
    }

    #[test]
    fn free_fall_follows_gravity() {
        let params = SimParams { damping: 0.0, self_collision: false, ..SimParams::default() };
        let mesh = ClothMesh::grid(4, 4, 0.00625).unwrap();
        let state = ClothState::flat(&mesh, 0.5);
        let (h, k) = (params.substep_dt(), 5.0 * params.substeps as f32);
        let mut sim = ClothSim::new(mesh, 0.001, params, &state).unwrap();
        for _ in 0..5 {
            sim.step();
        }
        // Symplectic Euler: z drop after k substeps of h is g h² k(k+1)/2.
        let want = 9.81 * h * h * k * (k + 1.0) / 2.0;
        let z = sim.state().positions[5].z;
        assert!(((0.5 - z) - want).abs() < 1e-5, "drop {} want {want}", 0.5 - z);
        assert!((sim.max_speed() - 9.81 * 0.05).abs() < 1e-3);
        // Past the speed clamp the fall no longer accelerates.
        for _ in 0..10 {
            sim.step();
        }
        assert!((sim.max_speed() - sim.params().max_speed).abs() < 1e-4, "{}", sim.max_speed());
    }

    #[test]
    fn grasp_takes_particles_within_reach() {
        let params = SimParams { grasp_all_in_reach: true, ..SimParams::default() };
        let mut sim = ClothSim::flat(&TowelParams::default(), params).unwrap();
        let corner = sim.state().positions[0];
        sim.set_picker_position(0, Point3::new(corner.x, corner.y, 0.0)).unwrap();
        let n = sim.grasp(0).unwrap();
        // Reach 11.25 mm from a point 2.5 mm below the corner: (0,0), (0,1), (1,0), (1,1).
        assert_eq!(n, 4);
        let mut held = sim.grasped(0).unwrap();
        held.sort();
        assert_eq!(held, vec![0, 1, 48, 49]);
        sim.release(0).unwrap();
        // The default grasp takes the nearest particle only.
        let mut sim = ClothSim::flat(&TowelParams::default(), SimParams::default()).unwrap();
        sim.set_picker_position(0, Point3::new(corner.x + 0.006, corner.y, 0.0)).unwrap();
        assert_eq!(sim.grasp(0).unwrap(), 1);
        assert_eq!(sim.grasped(0).unwrap(), vec![1]);
        // Nothing in reach: nothing held.
        sim.set_picker_position(1, Point3::new(0.0, 0.0, 0.05)).unwrap();
        assert_eq!(sim.grasp(1).unwrap(), 0);
        sim.release(0).unwrap();
        assert!(sim.grasped(0).unwrap().is_empty());
        assert!(sim.grasp(2).is_err());
    }
}
