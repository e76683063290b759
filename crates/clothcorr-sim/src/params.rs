//! Towel and solver parameters, with SoftGym's values as defaults. Units are SI (m, kg, s, m/N).

use serde::{Deserialize, Serialize};

use crate::{ClothMesh, SimError};

/// The towel: a `rows × cols` particle grid. Defaults are SoftGym's square towel.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TowelParams {
    /// Particle rows (along +y).
    pub rows: usize,
    /// Particle columns (along +x).
    pub cols: usize,
    /// Rest distance between grid neighbours, metres (SoftGym: 0.00625, a 0.30 m towel).
    pub spacing: f32,
    /// Total mass, kg (SoftGym: 0.0054), spread evenly over the particles.
    pub mass: f32,
}

impl Default for TowelParams {
    fn default() -> Self {
        Self { rows: 48, cols: 48, spacing: 0.00625, mass: 0.0054 }
    }
}

impl TowelParams {
    /// The towel's grid mesh.
    pub fn mesh(&self) -> Result<ClothMesh, SimError> {
        if !(self.spacing.is_finite() && self.spacing > 1e-4 && self.spacing < 1.0) {
            return Err(SimError::InvalidParam {
                name: "spacing",
                value: self.spacing as f64,
                hint: "pass a particle spacing between 1e-4 and 1 m",
            });
        }
        if !(self.mass.is_finite() && self.mass > 0.0) {
            return Err(SimError::InvalidParam {
                name: "mass",
                value: self.mass as f64,
                hint: "pass a positive total mass in kg",
            });
        }
        ClothMesh::grid(self.rows, self.cols, self.spacing)
    }
}

/// The damping (1/s) that [`crate::scene::crumple`] drops a towel with: a towel falling from a
/// metre should reach the table in well under a second, not at the manipulation damping's
/// 0.22 m/s.
pub const FREE_FALL_DAMPING: f32 = 2.0;

/// Solver, contact, picker and pick-and-place parameters.
///
/// Compliances are XPBD's α (m/N, the inverse of a stiffness). A particle of the default towel
/// weighs 2.3 mg (inverse mass 4.3e5 1/kg), so with h = dt/substeps = 2.5 ms the scaled
/// compliance α/h² is comparable to the inverse masses only from α ≈ 1 m/N up: below that a
/// constraint acts as rigid and its stiffness is set by how far one projection per substep
/// converges. One projection removes the fraction `f = w / (w + α/h²)` of a constraint's error
/// (w = sum of the two inverse masses), which is what FleX's stiffness in [0, 1] means per
/// iteration; so `α = h² w (1 − f) / f`. See the README's Simulator section for the values.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SimParams {
    /// Time per step, s (SoftGym: 0.01).
    pub dt: f32,
    /// XPBD substeps per step, one constraint iteration each (Macklin et al. 2019).
    pub substeps: usize,
    /// Gravitational acceleration along −z, m/s².
    pub gravity: f32,
    /// Linear velocity damping, 1/s: v ← v (1 − damping h) each substep. Heavy on purpose
    /// (45): it stands in for air drag on this very light towel (60 g/m²) and for the
    /// dissipation of FleX's iterative solver. With little damping (2 /s) the layer carried at
    /// 7.5 cm swings, sags onto the cloth below and rolls the fold line past the middle, so the
    /// top layer lands shifted outwards: a corner fold's corner 21–27 mm beyond its place
    /// point, and the particles 12.3 mm (mean) from the ideal mirrored fold. From 40 /s the
    /// carried layer trails straight: at 45 /s corner folds and two-arm half folds land within
    /// 6 mm (`examples/fold_accuracy`; 7.0 mm from the ideal fold at 40 /s, 8.2 mm at 60 /s).
    /// Physical drag on the towel's faces (ρ C_d A / 2m ≈ 12 1/m, quadratic) was tried and
    /// barely helped (32.8 mm mean corner error). At exactly 40 /s a towel hung from two corners
    /// jammed one edge at 34 % stretch (self-collision against stretch; 2.0 % at 30, 45 and
    /// 50 /s). The cost: free fall tends to g / damping ≈ 0.22 m/s and the top layer keeps
    /// creeping after the 20 settle steps, so drops are slow, which [`crate::scene::crumple`]
    /// avoids by dropping with [`FREE_FALL_DAMPING`].
    pub damping: f32,
    /// Stretch (4-neighbour) compliance, m/N. 0: as stiff as the solver converges.
    pub stretch_compliance: f32,
    /// Projections of the stretch constraints per substep (1: one, as every other set). More
    /// converge the inextensible stretch further for a fraction of a substep's cost. Serialized
    /// only when not 1, so that caches fingerprinted without it stay current.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub stretch_iterations: usize,
    /// Shear (both cell diagonals) compliance, m/N.
    pub shear_compliance: f32,
    /// Bending (i±2 along rows and columns) compliance, m/N.
    pub bend_compliance: f32,
    /// Long-range attachments (Kim et al. 2012): while grasped, no particle may be farther from
    /// a grasped particle than their rest distance. Keeps the hanging stretch low at few substeps.
    pub long_range_attachments: bool,
    /// Only particles higher than this above their table contact height are tethered, m: a
    /// particle lying on or near the table is held by friction, and tethering it drags the
    /// towel towards a lifted corner regardless of friction.
    pub attachment_min_height: f32,
    /// Particle–particle self-collision on or off.
    pub self_collision: bool,
    /// Passes over the self-collision pairs per substep. One pass left pairs of a crumpled
    /// towel up to 2.8 mm inside the collision distance (pushing one pair apart presses its
    /// particles into their other contacts); three leave none closer than 3.4 mm.
    pub collision_iterations: usize,
    /// Minimum distance kept between two particles that are not grid neighbours, m (FleX's
    /// particle collision distance: 0.005). It is also the layer thickness of a fold.
    pub collision_distance: f32,
    /// Pairs within this many grid steps in both directions in the rest pose are not collided
    /// (FleX's SelfCollideFilter, by grid distance). 1 (the default) filters the 8
    /// stretch/shear partners; the next ring (the bend partners and the knight's-move pairs) lies
    /// 12.5–17.7 mm apart at rest, beyond the 12 mm search radius, so a flat layer gives no pairs
    /// and the pair list holds cross-layer pairs. 2 filters that ring too.
    pub collision_filter_ring: usize,
    /// Extra search radius of the cached self-collision pair list, m (a Verlet skin). The list is
    /// rebuilt once any particle has moved more than half of it relative to the others.
    pub collision_skin: f32,
    /// Cloth-on-cloth friction coefficient (FleX's particle friction: 1.0).
    pub self_friction: f32,
    /// Height at which particles rest on the table, m (half the collision distance: particles
    /// are spheres of diameter `collision_distance`).
    pub table_offset: f32,
    /// Static friction coefficient of the table.
    pub table_static_friction: f32,
    /// Dynamic friction coefficient of the table (SoftGym: 0.75).
    pub table_dynamic_friction: f32,
    /// Speed clamp, m/s, so that no particle moves more than `max_speed · h` per substep:
    /// nothing tunnels through the table or a cloth layer, and the pair list stays valid.
    pub max_speed: f32,
    /// Picker radius, m (SoftGym: 0.005). A grasp takes the nearest particle within
    /// `picker_radius + PARTICLE_RADIUS` (or all of them, see `grasp_all_in_reach`).
    pub picker_radius: f32,
    /// false (SoftGym's default picker): a grasp holds the one nearest particle in reach. true
    /// (SoftGym's `large_grasp`): every particle in reach. A held patch keeps its orientation
    /// while the cloth turns over in a fold, which twists the cloth and throws the corner up on
    /// release (measured here: the corner landed 26 mm beyond the place point).
    pub grasp_all_in_reach: bool,
    /// The farthest a picker moves in one step, m (FabricFlowNet: 0.005).
    pub picker_step: f32,
    /// Height the pickers hover at before and after an action, m (FabricFlowNet: 0.10).
    pub hover_height: f32,
    /// Height a grasp is lifted to and carried at, m (FabricFlowNet: 0.075).
    pub lift_height: f32,
    /// The grasped particles are lowered to this height above the surface under the place point
    /// (one layer thickness higher than resting there), then dropped: lowering all the way
    /// presses cloth into the layer below.
    pub place_clearance: f32,
    /// Most settle steps after the release (FabricFlowNet: 20).
    pub settle_steps: usize,
    /// Settling (and the rise after the release) ends once every particle is slower than this,
    /// m/s (FleX's sleep threshold: 0.02).
    pub sleep_speed: f32,
    /// Lower corner of the workspace, m: pick and place points must lie inside.
    pub workspace_min: [f32; 3],
    /// Upper corner of the workspace, m.
    pub workspace_max: [f32; 3],
}

fn one() -> usize {
    1
}

fn is_one(n: &usize) -> bool {
    *n == 1
}

impl Default for SimParams {
    fn default() -> Self {
        Self {
            dt: 0.01,
            substeps: 4,
            gravity: 9.81,
            damping: 45.0,
            stretch_compliance: 0.0,
            stretch_iterations: 1,
            shear_compliance: 1.0,
            bend_compliance: 1000.0,
            long_range_attachments: true,
            attachment_min_height: 0.02,
            self_collision: true,
            collision_iterations: 3,
            collision_distance: 0.005,
            collision_filter_ring: 1,
            collision_skin: 0.007,
            self_friction: 1.0,
            table_offset: 0.0025,
            table_static_friction: 0.9,
            table_dynamic_friction: 0.75,
            max_speed: 0.6,
            picker_radius: 0.005,
            grasp_all_in_reach: false,
            picker_step: 0.005,
            hover_height: 0.10,
            lift_height: 0.075,
            place_clearance: 0.005,
            settle_steps: 20,
            sleep_speed: 0.02,
            workspace_min: [-0.5, -0.5, -0.01],
            workspace_max: [0.5, 0.5, 0.3],
        }
    }
}

impl SimParams {
    /// Substep length h = dt / substeps, s.
    pub fn substep_dt(&self) -> f32 {
        self.dt / self.substeps as f32
    }

    /// Checks that every parameter is finite and in its meaningful range.
    pub fn validate(&self) -> Result<(), SimError> {
        let positive: [(&'static str, f32); 6] = [
            ("dt", self.dt),
            ("collision_distance", self.collision_distance),
            ("max_speed", self.max_speed),
            ("picker_step", self.picker_step),
            ("hover_height", self.hover_height),
            ("lift_height", self.lift_height),
        ];
        for (name, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(SimError::InvalidParam {
                    name,
                    value: value as f64,
                    hint: "must be finite and positive",
                });
            }
        }
        let non_negative: [(&'static str, f32); 13] = [
            ("attachment_min_height", self.attachment_min_height),
            ("gravity", self.gravity),
            ("damping", self.damping),
            ("stretch_compliance", self.stretch_compliance),
            ("shear_compliance", self.shear_compliance),
            ("bend_compliance", self.bend_compliance),
            ("collision_skin", self.collision_skin),
            ("self_friction", self.self_friction),
            ("table_offset", self.table_offset),
            ("table_static_friction", self.table_static_friction),
            ("table_dynamic_friction", self.table_dynamic_friction),
            ("picker_radius", self.picker_radius),
            ("place_clearance", self.place_clearance),
        ];
        for (name, value) in non_negative {
            if !(value.is_finite() && value >= 0.0) {
                return Err(SimError::InvalidParam {
                    name,
                    value: value as f64,
                    hint: "must be finite and not negative",
                });
            }
        }
        if self.collision_iterations > 100 {
            return Err(SimError::InvalidParam {
                name: "collision_iterations",
                value: self.collision_iterations as f64,
                hint: "must be at most 100",
            });
        }
        if !(1..=1000).contains(&self.substeps) {
            return Err(SimError::InvalidParam {
                name: "substeps",
                value: self.substeps as f64,
                hint: "must be between 1 and 1000",
            });
        }
        if !(1..=100).contains(&self.stretch_iterations) {
            return Err(SimError::InvalidParam {
                name: "stretch_iterations",
                value: self.stretch_iterations as f64,
                hint: "must be between 1 and 100",
            });
        }
        if self.damping * self.substep_dt() >= 1.0 {
            return Err(SimError::InvalidParam {
                name: "damping",
                value: self.damping as f64,
                hint: "damping * dt / substeps must be below 1",
            });
        }
        if !(self.sleep_speed.is_finite() && self.sleep_speed >= 0.0) {
            return Err(SimError::InvalidParam {
                name: "sleep_speed",
                value: self.sleep_speed as f64,
                hint: "must be finite and not negative",
            });
        }
        for a in 0..3 {
            let (lo, hi) = (self.workspace_min[a], self.workspace_max[a]);
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(SimError::InvalidParam {
                    name: "workspace_min/workspace_max",
                    value: lo as f64,
                    hint: "each lower bound must be finite and below its upper bound",
                });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stretch_iterations_is_written_only_when_not_one() {
        // Suite caches fingerprint the serialized parameters: the default must not change them.
        let json = serde_json::to_string(&SimParams::default()).unwrap();
        assert!(!json.contains("stretch_iterations"));
        let four = SimParams { stretch_iterations: 4, ..SimParams::default() };
        let json = serde_json::to_string(&four).unwrap();
        assert!(json.contains("\"stretch_iterations\":4"));
        let back: SimParams = serde_json::from_str(&json).unwrap();
        assert_eq!(back, four);
        assert!(SimParams { stretch_iterations: 0, ..SimParams::default() }.validate().is_err());
    }
}
