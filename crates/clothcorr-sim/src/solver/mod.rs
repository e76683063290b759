//! The XPBD solver: small steps (Macklin et al. 2019), one Gauss–Seidel pass of every constraint
//! per substep, then self-collision, table contact and the velocity update.
//!
//! Layout: positions and inverse masses share one `[f32; 4]` per particle (a constraint touches
//! one cache line per particle); constraints are sorted by particle index for locality.
//!
//! The substep's passes, one concern per module: [`integrator`] (prediction, velocity update),
//! [`pickers`] (grasps, the grasped particles' motion), [`constraints`] (distance constraints,
//! their colouring and projection, long-range attachments) and [`contacts`] (the pair list, the
//! self-collision passes and their friction, the table).

mod constraints;
mod contacts;
#[allow(unsafe_code)]
mod integrator;
mod pickers;

use nalgebra::{Point3, Vector3};
use wide::f32x4;

use self::constraints::{ConstraintSet, grid_constraints};
use self::contacts::{Contact, apply_contact_velocities, maintain_pairs};
use self::pickers::Picker;
use crate::collision::CellGrid;
#[cfg(target_arch = "x86_64")]
use crate::simd::Particles4;
use crate::simd::{ParticleLanes, Particles1};
use crate::{ClothMesh, ClothState, PARTICLE_RADIUS, SimError, SimParams, TowelParams};
use clothcorr_io::dispatched;

/// Number of pickers (robot arms) a simulation has.
pub const MAX_PICKERS: usize = 2;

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

/// How far outside the workspace (m) a particle of a state given to the simulation may be.
const STATE_MARGIN: f32 = 1.0;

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
        let cols = mesh.cols;
        let [stretch, shear, bend] = grid_constraints(&mesh);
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
        let workspace = (self.params.workspace_min, self.params.workspace_max);
        state.check_plausible(&self.mesh, workspace, STATE_MARGIN)?;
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

    /// The towel's mesh.
    pub fn mesh(&self) -> &ClothMesh {
        &self.mesh
    }

    /// The simulation's settings.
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

    /// [`substep`]'s body, `W::P` particles at a time in the per-particle loops.
    #[inline(always)]
    fn substep_body<W: ParticleLanes>(
        &mut self,
        h: f32,
        pickers_now: &[Point3<f32>; MAX_PICKERS],
        bend_h: Option<f32>,
    ) {
        let self_collision = self.params.self_collision;
        let check = self_collision && self.pairs_valid;
        let (mut lo, mut hi) = self.predict::<W>(h, check);
        self.place_grasped(pickers_now, check, &mut lo, &mut hi);
        if self_collision {
            maintain_pairs(self, lo, hi);
        }
        self.project_constraints(h, bend_h);
        if self_collision {
            self.solve_collisions();
        }
        self.update_velocities::<W>(h);
        if self_collision {
            let p = &self.params;
            apply_contact_velocities(&mut self.v, &self.contacts, p.self_friction, h);
        }
        self.counters.substeps += 1;
    }
}

dispatched!(
    /// One substep of length `h`; bending is projected when `bend_h` gives its step length.
    fn substep(
        sim: &mut ClothSim,
        h: f32,
        pickers_now: &[Point3<f32>; MAX_PICKERS],
        bend_h: Option<f32>
    ) => ClothSim::substep_body::<Particles1 | Particles1 | Particles4>
);

/// `|v|²`, summed x, y, z in that order.
#[inline]
pub(super) fn norm_sq(v: [f32; 3]) -> f32 {
    v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
}

/// [`norm_sq`] of lanes 0–2, summed in the same order (the same bits).
#[inline]
pub(super) fn norm_sq4(v: f32x4) -> f32 {
    let s = (v * v).to_array();
    s[0] + s[1] + s[2]
}

/// The largest [`norm_sq4`] of `vector(i)` for `i` in `0..n` (0 when `n` = 0), four at a time:
/// lane-wise sums in the same order give the same bits, and one vector max per four particles
/// replaces a serial chain of scalar maxima. The values are finite squared norms (≥ +0).
// Always inlined: compiled inside `maintain_pairs`' `dispatched!` versions.
#[inline(always)]
pub(super) fn max_norm_sq(n: usize, vector: impl Fn(usize) -> f32x4) -> f32 {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_instruction_set_gives_the_same_bits() {
        // A corner fold of a small towel with self-collision, run with each version of the
        // dispatched functions (see `isa`), must give the baseline's bits. 15 x 17 = 255
        // particles: the four-particle loops leave three to the one-particle ones.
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
}
