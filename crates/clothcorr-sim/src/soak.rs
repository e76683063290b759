//! A soak test of the simulator: thousands of seeded random pick-and-places on one towel, the
//! extremes included, with the towel checked during and after every action.
//!
//! Each action is drawn by [`ActionGenerator`] from the towel's current state (a
//! [`ChaCha8Rng`] seeded once, so the same seed gives the same actions and the same bits). Every
//! simulated step of the action is measured ([`Measures`]: non-finite coordinates, the lowest
//! particle, the fastest particle, the most stretched stretch edge) and, after the action, the
//! closest pair of particles that are not rest-pose grid neighbours. [`SoakBounds`] then flags
//! what lies outside the simulator's own invariants; each bound is derived from [`SimParams`]
//! and the mesh, never from what a soak measured (see [`SoakBounds::new`]).
//!
//! ```
//! use clothcorr_sim::soak::{SoakConfig, ViolationKind, soak};
//! use clothcorr_sim::{SimParams, TowelParams};
//!
//! let config = SoakConfig {
//!     towel: TowelParams { rows: 12, cols: 12, ..TowelParams::default() },
//!     params: SimParams::default(),
//!     actions: 3,
//!     seed: 7,
//! };
//! let report = soak(&config, |record| println!("{:?}: {:?}", record.kind, record.violations))
//!     .unwrap();
//! assert_eq!(report.actions, 3);
//! assert_eq!(report.violations[&ViolationKind::NonFinite], 0);
//! println!("{} violations, final state {}", report.violation_count(), report.final_state_hash);
//! ```

use std::collections::BTreeMap;
use std::time::Instant;

use nalgebra::Point3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::{
    Arm, ClothMesh, ClothSim, ClothState, PickPlace, SimError, SimParams, TowelParams,
    min_distance_between_non_neighbours,
};

/// Why a soak could not run (a failed action is a [`Violation`], not an error).
#[derive(Debug, thiserror::Error)]
pub enum SoakError {
    /// The towel or the parameters were refused by the simulator.
    #[error("cannot build the soaked towel: {0}")]
    Sim(#[from] SimError),
    /// A soak of no action.
    #[error("a soak needs at least one action; pass --actions 1 or more")]
    NoActions,
}

/// A soak of one towel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SoakConfig {
    /// The towel, starting flat at the origin.
    pub towel: TowelParams,
    /// The simulator's parameters (the bounds follow from them).
    pub params: SimParams,
    /// Pick-and-places to run one after another on the same towel.
    pub actions: usize,
    /// Seed of the action generator.
    pub seed: u64,
}

/// The margin below the table contact height that still counts as on the table, m. The contact
/// puts a free particle exactly at `table_offset`, and grasped particles never go lower than a
/// layer above the surface, so any lower particle is a contact failure; 1 µm is thousands of f32
/// roundings at these magnitudes (ulp(2.5 mm) ≈ 2.3e-10 m) and far below anything visible.
pub const TABLE_TOLERANCE: f32 = 1e-6;

/// The largest relative stretch of a stretch edge (4-neighbour) tolerated at any step, as a
/// fraction of the rest length. Stretch has compliance 0 (as stiff as the solver converges);
/// the physics tests hold a towel hung from two corners (its own weight on two particles, the
/// heaviest static load a grasp gives) below 3 % at its worst edge, and measure 2.0 %. A soak
/// adds dynamics (a lift at the picker speed, a drop, repeated grasps, two arms pulling up to
/// 90 % of the rest distance apart), so the bound is the limit of a towel that still looks like
/// a towel: 10 %, three times the static test's bound. The failure it is there to catch, an edge
/// jammed by self-collision against stretch, measured 34 % (see [`SimParams::damping`]).
pub const MAX_STRETCH: f32 = 0.10;

/// What a soak flags. Bounds in metres, m/s and fractions.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SoakBounds {
    /// Lowest particle centre allowed, m: `table_offset − TABLE_TOLERANCE`.
    pub min_z: f32,
    /// Fastest particle allowed after any step, m/s: the solver's speed clamp,
    /// [`SimParams::max_speed`].
    pub max_speed: f32,
    /// Largest relative stretch of a stretch edge allowed at any step ([`MAX_STRETCH`]).
    pub max_stretch: f32,
    /// Closest two particles that are not rest-pose grid neighbours may come after an action,
    /// m: half the grid spacing (at most `collision_distance`), the bound of the simulator's
    /// physics tests: 3.125 mm, 62.5 % of the 5 mm collision distance, for the default towel. A
    /// fold's layers rest `collision_distance` apart; layers passing through each other bring
    /// pairs far closer.
    pub min_pair_distance: f32,
}

impl SoakBounds {
    /// The bounds for `params` and a towel of grid `spacing` (m). Each is an invariant the
    /// simulator claims, not a measured figure:
    ///
    /// - the table contact keeps every free particle at `table_offset` or above ([`TABLE_TOLERANCE`]);
    /// - the speed clamp, `max_speed` (0.6 m/s), bounds every particle's speed;
    /// - stretch stays within [`MAX_STRETCH`];
    /// - self-collision keeps non-neighbours `collision_distance` apart, with the physics tests'
    ///   tolerance: never closer than half the spacing (3.125 mm for the default towel).
    pub fn new(params: &SimParams, spacing: f32) -> Self {
        Self {
            min_z: params.table_offset - TABLE_TOLERANCE,
            max_speed: params.max_speed,
            max_stretch: MAX_STRETCH,
            min_pair_distance: (0.5 * spacing).min(params.collision_distance),
        }
    }

    /// The violations `m` shows, one per kind at most, with the offending value.
    pub fn check(&self, m: &Measures) -> Vec<(ViolationKind, f32, f32)> {
        let mut out = Vec::new();
        if m.non_finite > 0 {
            out.push((ViolationKind::NonFinite, m.non_finite as f32, 0.0));
        }
        // A NaN measure is a violation too.
        let below = |v: f32, lo: f32| v.is_nan() || v < lo;
        let above = |v: f32, hi: f32| v.is_nan() || v > hi;
        if below(m.min_z, self.min_z) {
            out.push((ViolationKind::BelowTable, m.min_z, self.min_z));
        }
        if above(m.max_speed, self.max_speed) {
            out.push((ViolationKind::Speed, m.max_speed, self.max_speed));
        }
        if above(m.max_stretch, self.max_stretch) {
            out.push((ViolationKind::Stretch, m.max_stretch, self.max_stretch));
        }
        if let Some(d) = m.min_pair_distance
            && below(d, self.min_pair_distance)
        {
            out.push((ViolationKind::Interpenetration, d, self.min_pair_distance));
        }
        out
    }
}

/// The kinds of violation a soak counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ViolationKind {
    /// A NaN or infinite position or velocity coordinate.
    NonFinite,
    /// A particle centre below [`SoakBounds::min_z`].
    BelowTable,
    /// A particle faster than [`SoakBounds::max_speed`].
    Speed,
    /// A stretch edge longer than `1 + max_stretch` times its rest length.
    Stretch,
    /// Two non-neighbours closer than [`SoakBounds::min_pair_distance`].
    Interpenetration,
    /// The simulator refused a generated action (a bug of the generator or of the simulator).
    ActionFailed,
}

impl ViolationKind {
    /// Every kind, in report order.
    pub const ALL: [ViolationKind; 6] = [
        Self::NonFinite,
        Self::BelowTable,
        Self::Speed,
        Self::Stretch,
        Self::Interpenetration,
        Self::ActionFailed,
    ];
}

/// One flagged action.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Violation {
    /// What was violated.
    pub kind: ViolationKind,
    /// The action (0-based) during or after which it happened.
    pub action: usize,
    /// The worst value of the action (for `non_finite`, the count of bad coordinates).
    pub value: f32,
    /// The bound it broke.
    pub bound: f32,
    /// The action's kind and, for `action_failed`, the simulator's message.
    pub detail: String,
}

/// Measured quantities of a state or of all the states of an action.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Measures {
    /// NaN or infinite position and velocity coordinates (the largest count of one state).
    pub non_finite: usize,
    /// Lowest particle centre, m.
    pub min_z: f32,
    /// Fastest particle, m/s.
    pub max_speed: f32,
    /// Largest relative stretch of a stretch (4-neighbour) edge, (length − rest) / rest.
    pub max_stretch: f32,
    /// Closest pair of particles that are not rest-pose grid neighbours, m; `None` when not
    /// measured or when no pair lies within the search radius (`collision_distance`).
    pub min_pair_distance: Option<f32>,
}

impl Measures {
    /// Nothing measured yet: the identity of [`merge`](Self::merge).
    pub const EMPTY: Measures = Measures {
        non_finite: 0,
        min_z: f32::INFINITY,
        max_speed: 0.0,
        max_stretch: f32::NEG_INFINITY,
        min_pair_distance: None,
    };

    /// The worst of `self` and `other`, quantity by quantity (a NaN wins, so it is seen).
    pub fn merge(self, other: Measures) -> Measures {
        let min = |a: f32, b: f32| if a.is_nan() || b.is_nan() { f32::NAN } else { a.min(b) };
        let max = |a: f32, b: f32| if a.is_nan() || b.is_nan() { f32::NAN } else { a.max(b) };
        Measures {
            non_finite: self.non_finite.max(other.non_finite),
            min_z: min(self.min_z, other.min_z),
            max_speed: max(self.max_speed, other.max_speed),
            max_stretch: max(self.max_stretch, other.max_stretch),
            min_pair_distance: match (self.min_pair_distance, other.min_pair_distance) {
                (Some(a), Some(b)) => Some(min(a, b)),
                (a, b) => a.or(b),
            },
        }
    }
}

/// Measures `state` of a towel with `mesh`; with `pairs`, also the closest non-neighbour pair
/// within `search_radius` m (the simulator's own pair search,
/// [`min_distance_between_non_neighbours`]).
pub fn measure(mesh: &ClothMesh, state: &ClothState, pairs: Option<f32>) -> Measures {
    let n = mesh.len().min(state.positions.len()).min(state.velocities.len());
    let p = |i: usize| {
        let q = state.positions[i];
        [q.x, q.y, q.z]
    };
    let v = |i: usize| {
        let u = state.velocities[i];
        [u.x, u.y, u.z]
    };
    let mut m = measure_cheap(mesh, n, p, v);
    if let Some(radius) = pairs {
        m.min_pair_distance =
            min_distance_between_non_neighbours(mesh, &state.positions, radius).map(|b| b.0);
    }
    m
}

/// Everything but the pair distance, O(particles).
fn measure_cheap(
    mesh: &ClothMesh,
    n: usize,
    pos: impl Fn(usize) -> [f32; 3],
    vel: impl Fn(usize) -> [f32; 3],
) -> Measures {
    let nan_max = |a: f32, b: f32| if a.is_nan() || b.is_nan() { f32::NAN } else { a.max(b) };
    let nan_min = |a: f32, b: f32| if a.is_nan() || b.is_nan() { f32::NAN } else { a.min(b) };
    let mut m = Measures::EMPTY;
    let mut max_speed2 = 0.0f32;
    for i in 0..n {
        let (x, v) = (pos(i), vel(i));
        m.non_finite += x.iter().chain(&v).filter(|c| !c.is_finite()).count();
        m.min_z = nan_min(m.min_z, x[2]);
        max_speed2 = nan_max(max_speed2, v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
    }
    m.max_speed = max_speed2.sqrt();
    let d2 = |a: usize, b: usize| {
        let (x, y) = (pos(a), pos(b));
        let d = [x[0] - y[0], x[1] - y[1], x[2] - y[2]];
        d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
    };
    let mut max_len2 = 0.0f32;
    let cols = mesh.cols;
    for a in 0..n {
        if (a % cols) + 1 < cols && a + 1 < n {
            max_len2 = nan_max(max_len2, d2(a, a + 1));
        }
        if a + cols < n {
            max_len2 = nan_max(max_len2, d2(a, a + cols));
        }
    }
    m.max_stretch = max_len2.sqrt() / mesh.spacing - 1.0;
    m
}

/// The kinds of action the generator draws, each with equal probability.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActionKind {
    /// One arm: a random particle to a random point up to 0.3 m away.
    OneArm,
    /// Two arms: two random particles, their place points no farther apart than 90 % of the
    /// particles' rest distance (the pickers are kinematic: farther would tear a real towel).
    TwoArms,
    /// One arm to a point on the workspace's boundary (an edge or a corner).
    EdgeReach,
    /// Two arms swapping places: each particle is carried to where the other was.
    ArmsCrossing,
    /// One arm picking the highest particle: the top of a fold or of a pile.
    TopLayerPick,
    /// One arm reaching down to the table under the highest particle: the bottom layer of a fold.
    BottomLayerPick,
    /// One arm carried and released at the workspace's ceiling (a lift at the limit, then a
    /// drop).
    LiftToLimit,
    /// One arm grasping the particle the previous action grasped first, again.
    RepeatGrasp,
    /// One arm reaching for empty table away from the towel (usually grasps nothing).
    Miss,
}

impl ActionKind {
    /// Every kind, in the order they are drawn from.
    pub const ALL: [ActionKind; 9] = [
        Self::OneArm,
        Self::TwoArms,
        Self::EdgeReach,
        Self::ArmsCrossing,
        Self::TopLayerPick,
        Self::BottomLayerPick,
        Self::LiftToLimit,
        Self::RepeatGrasp,
        Self::Miss,
    ];
}

/// Draws the soak's actions from the towel's current state, seeded.
#[derive(Debug, Clone)]
pub struct ActionGenerator {
    rng: ChaCha8Rng,
    min: [f32; 3],
    max: [f32; 3],
    last_grasped: Option<usize>,
}

impl ActionGenerator {
    /// A generator for pick and place points inside `params`' workspace.
    pub fn new(params: &SimParams, seed: u64) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
            min: params.workspace_min,
            max: params.workspace_max,
            last_grasped: None,
        }
    }

    /// Tells the generator which particle the last action grasped first (for
    /// [`ActionKind::RepeatGrasp`]).
    pub fn grasped(&mut self, particle: Option<usize>) {
        if particle.is_some() {
            self.last_grasped = particle;
        }
    }

    fn clamp(&self, p: Point3<f32>) -> Point3<f32> {
        Point3::new(
            p.x.clamp(self.min[0], self.max[0]),
            p.y.clamp(self.min[1], self.max[1]),
            p.z.clamp(self.min[2], self.max[2]),
        )
    }

    /// A point on the table (z = 0) up to `reach` m from `from`, inside the workspace.
    fn near(&mut self, from: Point3<f32>, reach: f32) -> Point3<f32> {
        let angle = self.rng.random_range(0.0..std::f32::consts::TAU);
        let r = reach * self.rng.random::<f32>().sqrt();
        self.clamp(Point3::new(from.x + r * angle.cos(), from.y + r * angle.sin(), 0.0))
    }

    /// A random particle and the pick point at it.
    fn particle(&mut self, state: &ClothState) -> (usize, Point3<f32>) {
        let i = self.rng.random_range(0..state.positions.len());
        (i, self.clamp(state.positions[i]))
    }

    /// Two distinct random particles and their clamped positions (the second moved half the
    /// towel away when the draw repeats the first).
    fn two_particles(
        &mut self,
        mesh: &ClothMesh,
        state: &ClothState,
    ) -> ((usize, Point3<f32>), (usize, Point3<f32>)) {
        let (a, pick_a) = self.particle(state);
        let (mut b, mut pick_b) = self.particle(state);
        if b == a {
            b = (a + mesh.len() / 2) % mesh.len();
            pick_b = self.clamp(state.positions[b]);
        }
        ((a, pick_a), (b, pick_b))
    }

    /// The next action for the towel in `state` (with `mesh`), and its kind.
    pub fn next(&mut self, mesh: &ClothMesh, state: &ClothState) -> (ActionKind, PickPlace) {
        let kind = ActionKind::ALL[self.rng.random_range(0..ActionKind::ALL.len())];
        let action = match kind {
            ActionKind::OneArm => {
                let (_, pick) = self.particle(state);
                PickPlace::one_arm(pick, self.near(pick, 0.3))
            }
            ActionKind::TwoArms => {
                let ((a, pick_a), (b, pick_b)) = self.two_particles(mesh, state);
                let place_a = self.near(pick_a, 0.2);
                let rest = mesh.rest_distance_squared(a, b).sqrt();
                let d = pick_b - pick_a;
                let turn = self.rng.random_range(-0.8f32..0.8);
                let (s, c) = turn.sin_cos();
                let dir = nalgebra::Vector2::new(c * d.x - s * d.y, s * d.x + c * d.y);
                let len = dir.norm().max(1e-6);
                let want = (len * self.rng.random_range(0.5f32..1.5)).min(0.9 * rest);
                let off = dir * (want / len);
                // Clamping both into the workspace box only shortens their separation.
                let place_b = self.clamp(Point3::new(place_a.x + off.x, place_a.y + off.y, 0.0));
                PickPlace::two_arms(
                    Arm { pick: pick_a, place: place_a },
                    Arm { pick: pick_b, place: place_b },
                )
            }
            ActionKind::EdgeReach => {
                let (_, pick) = self.particle(state);
                let t = self.rng.random_range(0.0f32..1.0);
                let side = self.rng.random_range(0..5);
                let (lo, hi) = (self.min, self.max);
                let along = |a: usize| lo[a] + t * (hi[a] - lo[a]);
                let place = match side {
                    0 => Point3::new(lo[0], along(1), 0.0),
                    1 => Point3::new(hi[0], along(1), 0.0),
                    2 => Point3::new(along(0), lo[1], 0.0),
                    3 => Point3::new(along(0), hi[1], 0.0),
                    _ => {
                        let corner = self.rng.random_range(0..4);
                        let x = if corner & 1 == 0 { lo[0] } else { hi[0] };
                        let y = if corner & 2 == 0 { lo[1] } else { hi[1] };
                        Point3::new(x, y, 0.0)
                    }
                };
                PickPlace::one_arm(pick, place)
            }
            ActionKind::ArmsCrossing => {
                let ((_, pick_a), (_, pick_b)) = self.two_particles(mesh, state);
                // Each to the other's pick point, moved 5 % of the way back: the places end
                // 90 % of the picks' distance apart, which the towel can span.
                let (a_xy, b_xy) =
                    (Point3::new(pick_a.x, pick_a.y, 0.0), Point3::new(pick_b.x, pick_b.y, 0.0));
                let place_a = self.clamp(b_xy + (a_xy - b_xy) * 0.05);
                let place_b = self.clamp(a_xy + (b_xy - a_xy) * 0.05);
                PickPlace::two_arms(
                    Arm { pick: pick_a, place: place_a },
                    Arm { pick: pick_b, place: place_b },
                )
            }
            ActionKind::TopLayerPick | ActionKind::BottomLayerPick => {
                let top = highest(state);
                let mut pick = self.clamp(state.positions[top]);
                if kind == ActionKind::BottomLayerPick {
                    pick.z = 0.0_f32.clamp(self.min[2], self.max[2]);
                }
                PickPlace::one_arm(pick, self.near(pick, 0.2))
            }
            ActionKind::LiftToLimit => {
                let (_, pick) = self.particle(state);
                let mut place = self.near(pick, 0.1);
                place.z = self.max[2];
                PickPlace::one_arm(pick, place)
            }
            ActionKind::RepeatGrasp => {
                let i = match self.last_grasped {
                    Some(i) if i < state.positions.len() => i,
                    _ => self.particle(state).0,
                };
                let pick = self.clamp(state.positions[i]);
                PickPlace::one_arm(pick, self.near(pick, 0.15))
            }
            ActionKind::Miss => {
                let (lo, hi) = (self.min, self.max);
                let mut pick = Point3::new(
                    self.rng.random_range(lo[0]..hi[0]),
                    self.rng.random_range(lo[1]..hi[1]),
                    0.0,
                );
                // Away from the towel: mirrored through the workspace's centre if it is over it.
                if nearest_xy(state, pick) < 0.02 {
                    pick.x = lo[0] + hi[0] - pick.x;
                    pick.y = lo[1] + hi[1] - pick.y;
                }
                PickPlace::one_arm(pick, self.near(pick, 0.2))
            }
        };
        (kind, action)
    }
}

/// The highest particle (the first of equals).
fn highest(state: &ClothState) -> usize {
    let mut best = 0;
    for (i, p) in state.positions.iter().enumerate() {
        if p.z > state.positions[best].z {
            best = i;
        }
    }
    best
}

/// The horizontal distance from `p` to the nearest particle, m.
fn nearest_xy(state: &ClothState, p: Point3<f32>) -> f32 {
    state
        .positions
        .iter()
        .map(|q| ((q.x - p.x).powi(2) + (q.y - p.y).powi(2)).sqrt())
        .fold(f32::INFINITY, f32::min)
}

/// FNV-1a over the bits of the state's positions and velocities, in particle order.
pub fn state_hash(state: &ClothState) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let coords = state.positions.iter().map(|p| p.coords).chain(state.velocities.iter().copied());
    for v in coords {
        for c in v.iter() {
            for b in c.to_bits().to_le_bytes() {
                h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
            }
        }
    }
    h
}

/// One hash of several soaks' final states: FNV-1a over their [`SoakReport::final_state_hash`]
/// strings in order, as 16 hex digits.
pub fn combined_hash(reports: &[SoakReport]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for r in reports {
        for b in r.final_state_hash.bytes() {
            h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
        }
    }
    format!("{h:016x}")
}

/// The worst value of one quantity over a soak, and where.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Worst {
    /// The value (units of the quantity).
    pub value: f32,
    /// The action (0-based) that gave it.
    pub action: usize,
}

/// The worst value of each quantity over a soak.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WorstValues {
    /// Lowest particle centre, m.
    pub min_z: Worst,
    /// Fastest particle, m/s.
    pub max_speed: Worst,
    /// Largest relative edge stretch.
    pub max_stretch: Worst,
    /// Closest non-neighbour pair after an action, m (`None`: never closer than the search
    /// radius, `collision_distance`).
    pub min_pair_distance: Option<Worst>,
    /// Most non-finite coordinates in one state.
    pub non_finite: Worst,
}

/// One action of a soak: what it was and what it measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActionRecord {
    /// Its index, 0-based.
    pub index: usize,
    /// Its kind.
    pub kind: ActionKind,
    /// The action itself (to replay it: the same seed gives the same actions).
    pub action: PickPlace,
    /// The worst measures over its simulated steps (no pair distance: it is measured at the
    /// end only).
    pub during: Measures,
    /// The measures of the state it left, every particle released and settled (at most
    /// `settle_steps`).
    pub after: Measures,
    /// Steps simulated.
    pub steps_simulated: usize,
    /// Particles grasped by each arm (empty when it failed).
    pub grasped: Vec<usize>,
    /// The violations it showed, during it or after.
    pub violations: Vec<Violation>,
    /// Of those, the kinds the state it left still showed.
    pub at_rest: Vec<ViolationKind>,
}

/// What a soak of one towel found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SoakReport {
    /// Particle rows of the towel.
    pub rows: usize,
    /// Particle columns.
    pub cols: usize,
    /// The seed.
    pub seed: u64,
    /// Actions run.
    pub actions: usize,
    /// The bounds checked.
    pub bounds: SoakBounds,
    /// Actions with a violation during them or in the state they left, by kind (every kind
    /// listed, zeros included).
    pub violations: BTreeMap<ViolationKind, usize>,
    /// Actions whose final state (released, settled) showed the violation, by kind.
    pub violations_at_rest: BTreeMap<ViolationKind, usize>,
    /// The first 20 violations.
    pub first_violations: Vec<Violation>,
    /// The worst value of each quantity during or after an action, and at which action.
    pub worst: WorstValues,
    /// The worst value of each quantity in the states the actions left.
    pub worst_at_rest: WorstValues,
    /// Actions drawn, by kind.
    pub action_kinds: BTreeMap<ActionKind, usize>,
    /// Actions in which no arm grasped anything.
    pub empty_grasps: usize,
    /// Steps simulated in all (the waits for an airborne towel to land included).
    pub steps_simulated: u64,
    /// Steps spent letting an airborne towel land before the next action
    /// ([`MAX_AIRBORNE_WAIT`]).
    pub airborne_wait_steps: u64,
    /// Self-collision pair list rebuilds in all.
    pub pair_list_rebuilds: u64,
    /// [`state_hash`] of the final state, as 16 hex digits.
    pub final_state_hash: String,
    /// Wall time, s.
    pub seconds: f64,
    /// Actions per second of wall time.
    pub actions_per_s: f64,
    /// Per action, in order: the worst measures during it and those of the state it left (for
    /// plots; not serialised).
    #[serde(skip)]
    pub series: Vec<(Measures, Measures)>,
}

impl SoakReport {
    /// Actions with a violation, all kinds together (an action with two kinds counts twice).
    pub fn violation_count(&self) -> usize {
        self.violations.values().sum()
    }
}

/// Runs `config.actions` seeded random pick-and-places on the flat towel of `config`, checking
/// every simulated step (cheap measures) and every action's end (all of them, the pair distance
/// too) against [`SoakBounds::new`]; calls `on_action` after each. A refused action is counted
/// as [`ViolationKind::ActionFailed`] and the soak goes on.
pub fn soak(
    config: &SoakConfig,
    mut on_action: impl FnMut(&ActionRecord),
) -> Result<SoakReport, SoakError> {
    if config.actions == 0 {
        return Err(SoakError::NoActions);
    }
    let t = Instant::now();
    let mut sim = ClothSim::flat(&config.towel, config.params.clone())?;
    let bounds = SoakBounds::new(&config.params, config.towel.spacing);
    let mut generator = ActionGenerator::new(&config.params, config.seed);
    let radius = config.params.collision_distance;
    let mut report = SoakReport {
        rows: config.towel.rows,
        cols: config.towel.cols,
        seed: config.seed,
        actions: config.actions,
        bounds,
        violations: ViolationKind::ALL.iter().map(|&k| (k, 0)).collect(),
        violations_at_rest: ViolationKind::ALL.iter().map(|&k| (k, 0)).collect(),
        first_violations: Vec::new(),
        worst: WorstValues::NONE,
        worst_at_rest: WorstValues::NONE,
        action_kinds: ActionKind::ALL.iter().map(|&k| (k, 0)).collect(),
        empty_grasps: 0,
        steps_simulated: 0,
        airborne_wait_steps: 0,
        pair_list_rebuilds: 0,
        final_state_hash: String::new(),
        seconds: 0.0,
        actions_per_s: 0.0,
        series: Vec::with_capacity(config.actions),
    };
    let mut state = sim.state();
    for index in 0..config.actions {
        // A towel released at the workspace's ceiling is still falling (at most ~0.22 m/s) when
        // the 20 settle steps end. Acting on it then grasps other particles than the ones
        // planned (it falls while the pickers come down), and two arms could then pull apart
        // particles closer along the cloth than their place points: a torn towel, the
        // generator's fault. So the soak lets an airborne towel land first (checked as part of
        // the next action).
        let mut during = Measures::EMPTY;
        let mut waited = 0;
        while waited < MAX_AIRBORNE_WAIT && airborne(&sim) {
            sim.step();
            during = during.merge(measure_cheap(
                sim.mesh(),
                sim.x.len(),
                |i| xyz(&sim.x[i]),
                |i| xyz(&sim.v[i]),
            ));
            waited += 1;
        }
        if waited > 0 {
            state = sim.state();
            report.airborne_wait_steps += waited as u64;
            report.steps_simulated += waited as u64;
        }
        let (kind, action) = generator.next(sim.mesh(), &state);
        *report.action_kinds.entry(kind).or_default() += 1;
        let mut first_grasped = None;
        let result = sim.pick_place_observed(&action, |s| {
            let n = s.x.len();
            let m = measure_cheap(s.mesh(), n, |i| xyz(&s.x[i]), |i| xyz(&s.v[i]));
            during = during.merge(m);
            if first_grasped.is_none() {
                first_grasped = (0..action.arms.len())
                    .find_map(|k| s.grasp_offsets(k).first().map(|g| g.0 as usize));
            }
        });
        generator.grasped(first_grasped);
        state = sim.state();
        let after = measure(sim.mesh(), &state, Some(radius));
        let measures = during.merge(after);
        let mut violations = Vec::new();
        let mut record_grasped = Vec::new();
        let mut steps = 0;
        match result {
            Ok(r) => {
                if r.grasped.iter().all(|&g| g == 0) {
                    report.empty_grasps += 1;
                }
                record_grasped = r.grasped.clone();
                steps = r.steps_simulated;
                report.steps_simulated += r.steps_simulated as u64;
            }
            Err(e) => violations.push(Violation {
                kind: ViolationKind::ActionFailed,
                action: index,
                value: f32::NAN,
                bound: f32::NAN,
                detail: format!("{kind:?}: {e}"),
            }),
        }
        for (k, value, bound) in bounds.check(&measures) {
            violations.push(Violation {
                kind: k,
                action: index,
                value,
                bound,
                detail: format!("{kind:?} {action:?}"),
            });
        }
        let at_rest: Vec<ViolationKind> = bounds.check(&after).into_iter().map(|v| v.0).collect();
        for v in &violations {
            *report.violations.entry(v.kind).or_default() += 1;
            if report.first_violations.len() < 20 {
                report.first_violations.push(v.clone());
            }
        }
        for &k in &at_rest {
            *report.violations_at_rest.entry(k).or_default() += 1;
        }
        report.worst.update(&measures, index);
        report.worst_at_rest.update(&after, index);
        report.series.push((during, after));
        let record = ActionRecord {
            index,
            kind,
            action,
            during,
            after,
            steps_simulated: steps,
            grasped: record_grasped,
            violations,
            at_rest,
        };
        on_action(&record);
    }
    report.pair_list_rebuilds = sim.counters().pair_list_rebuilds;
    report.final_state_hash = format!("{:016x}", state_hash(&state));
    report.seconds = t.elapsed().as_secs_f64();
    report.actions_per_s = config.actions as f64 / report.seconds.max(1e-9);
    Ok(report)
}

/// The most steps (3 s) the soak waits for an airborne towel (no particle within a layer of the
/// table) to land before the next action; VCD's crumple waits as long for a dropped towel.
pub const MAX_AIRBORNE_WAIT: usize = 300;

/// Whether no particle lies within one layer (`collision_distance`) of its table contact
/// height: the towel is in the air.
fn airborne(sim: &ClothSim) -> bool {
    let p = &sim.params;
    let floor = p.table_offset + p.collision_distance;
    sim.x.iter().all(|x| x[2] > floor)
}

fn xyz(p: &[f32; 4]) -> [f32; 3] {
    [p[0], p[1], p[2]]
}

impl WorstValues {
    /// Nothing seen yet.
    pub const NONE: WorstValues = WorstValues {
        min_z: Worst { value: f32::INFINITY, action: 0 },
        max_speed: Worst { value: 0.0, action: 0 },
        max_stretch: Worst { value: f32::NEG_INFINITY, action: 0 },
        min_pair_distance: None,
        non_finite: Worst { value: 0.0, action: 0 },
    };

    /// Keeps the worst of each quantity (the first action that reached it).
    pub fn update(&mut self, m: &Measures, action: usize) {
        update_worst(self, m, action);
    }
}

fn update_worst(worst: &mut WorstValues, m: &Measures, action: usize) {
    // NaN counts as worse than anything, so a NaN measure is kept.
    let lower = |new: f32, old: f32| new.is_nan() && !old.is_nan() || new < old;
    let higher = |new: f32, old: f32| new.is_nan() && !old.is_nan() || new > old;
    if lower(m.min_z, worst.min_z.value) {
        worst.min_z = Worst { value: m.min_z, action };
    }
    if higher(m.max_speed, worst.max_speed.value) {
        worst.max_speed = Worst { value: m.max_speed, action };
    }
    if higher(m.max_stretch, worst.max_stretch.value) {
        worst.max_stretch = Worst { value: m.max_stretch, action };
    }
    if m.non_finite as f32 > worst.non_finite.value {
        worst.non_finite = Worst { value: m.non_finite as f32, action };
    }
    if let Some(d) = m.min_pair_distance
        && worst.min_pair_distance.is_none_or(|w| lower(d, w.value))
    {
        worst.min_pair_distance = Some(Worst { value: d, action });
    }
}
