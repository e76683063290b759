//! FabricFlowNet's pick-and-place primitive, with one or two arms moving at once.

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use crate::{ClothSim, MAX_PICKERS, SimError, SimParams};

/// One arm of a pick-and-place: grasp at `pick`, release above `place` (world frame, metres).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Arm {
    /// Where the picker grasps, m.
    pub pick: Point3<f32>,
    /// Where it releases (above this point), m.
    pub place: Point3<f32>,
}

/// A pick-and-place action with one or two arms.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PickPlace {
    /// The arms, moving at once (one or two).
    pub arms: Vec<Arm>,
}

impl PickPlace {
    /// One arm from `pick` to `place`.
    pub fn one_arm(pick: Point3<f32>, place: Point3<f32>) -> Self {
        Self { arms: vec![Arm { pick, place }] }
    }

    /// Two arms at once.
    pub fn two_arms(first: Arm, second: Arm) -> Self {
        Self { arms: vec![first, second] }
    }

    /// Checks the arm count, that every coordinate is finite and inside the workspace.
    pub fn validate(&self, params: &SimParams) -> Result<(), SimError> {
        if self.arms.is_empty() || self.arms.len() > MAX_PICKERS {
            return Err(SimError::ArmCount { got: self.arms.len() });
        }
        for (k, arm) in self.arms.iter().enumerate() {
            for (name, p) in [("pick", arm.pick), ("place", arm.place)] {
                let value = [p.x, p.y, p.z];
                let what = format!("{name} point of arm {k}");
                if !value.iter().all(|c| c.is_finite()) {
                    return Err(SimError::NotFinite { what, value });
                }
                let (min, max) = (params.workspace_min, params.workspace_max);
                if (0..3).any(|a| value[a] < min[a] || value[a] > max[a]) {
                    return Err(SimError::OutOfWorkspace { what, value, min, max });
                }
            }
        }
        Ok(())
    }
}

/// What a pick-and-place did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PickPlaceReport {
    /// Steps simulated (each `dt` long).
    pub steps_simulated: usize,
    /// Picker moves not simulated: free-air travel above a resting towel, and the rise and
    /// settle steps left once the towel slept.
    pub steps_skipped: usize,
    /// Of the simulated steps, how many were settle steps after the rise.
    pub settle_steps: usize,
    /// Particles each arm grasped.
    pub grasped: Vec<usize>,
    /// Height of each picker when it released, m.
    pub release_z: Vec<f32>,
    /// Fastest particle at the end, m/s.
    pub final_max_speed: f32,
    /// Whether the towel ended slower than the sleep speed everywhere.
    pub settled: bool,
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Motion {
    /// Simulate every step.
    Simulate,
    /// Pickers hold nothing and the towel is not touched: skip the steps while it sleeps.
    SkipWhileAsleep,
}

impl ClothSim {
    /// Runs FabricFlowNet's pick-and-place: hover above the pick points → down to them → grasp →
    /// lift to `lift_height` → carry above the place points → lower to one layer above the
    /// surface there → release → rise to `hover_height` → settle (at most `settle_steps`, ending
    /// early once the towel sleeps). Pickers move at most `picker_step` per step, both arms
    /// together. Free-air travel above a sleeping towel is not simulated.
    pub fn pick_place(&mut self, action: &PickPlace) -> Result<PickPlaceReport, SimError> {
        self.pick_place_observed(action, |_| {})
    }

    /// [`pick_place`](Self::pick_place), calling `on_step` with the simulation after every
    /// simulated step (not after skipped ones, which change nothing but the pickers): to watch
    /// the towel during the action, as [`crate::soak`] does. `on_step` only reads, so the
    /// result is the same bits as `pick_place`'s.
    pub fn pick_place_observed(
        &mut self,
        action: &PickPlace,
        mut on_step: impl FnMut(&ClothSim),
    ) -> Result<PickPlaceReport, SimError> {
        action.validate(&self.params)?;
        let arms = &action.arms;
        let p = self.params.clone();
        let mut report = PickPlaceReport {
            steps_simulated: 0,
            steps_skipped: 0,
            settle_steps: 0,
            grasped: Vec::new(),
            release_z: Vec::new(),
            final_max_speed: 0.0,
            settled: false,
        };
        for k in 0..MAX_PICKERS {
            self.release(k)?;
        }
        let at = |q: Point3<f32>, z: f32| Point3::new(q.x, q.y, z);
        // The pickers start hovering above the pick points.
        for (k, arm) in arms.iter().enumerate() {
            self.set_picker_position(k, at(arm.pick, p.hover_height.max(arm.pick.z)))?;
        }
        let picks: Vec<_> = arms.iter().map(|a| a.pick).collect();
        self.move_pickers(&picks, Motion::SkipWhileAsleep, &mut report, &mut on_step)?;
        for k in 0..arms.len() {
            report.grasped.push(self.grasp(k)?);
        }
        let lifted: Vec<_> = arms.iter().map(|a| at(a.pick, p.lift_height.max(a.pick.z))).collect();
        self.move_pickers(&lifted, Motion::Simulate, &mut report, &mut on_step)?;
        let carried: Vec<_> =
            arms.iter().zip(&lifted).map(|(a, l)| at(a.place, l.z.max(a.place.z))).collect();
        self.move_pickers(&carried, Motion::Simulate, &mut report, &mut on_step)?;
        let lowered: Vec<_> = arms
            .iter()
            .enumerate()
            .map(|(k, a)| at(a.place, self.drop_height(k, a.place, carried[k].z)))
            .collect();
        self.move_pickers(&lowered, Motion::Simulate, &mut report, &mut on_step)?;
        for k in 0..arms.len() {
            report.release_z.push(self.picker_position(k)?.z);
            self.release(k)?;
        }
        let risen: Vec<_> =
            arms.iter().map(|a| at(a.place, p.hover_height.max(a.place.z))).collect();
        self.move_pickers(&risen, Motion::SkipWhileAsleep, &mut report, &mut on_step)?;
        for _ in 0..p.settle_steps {
            if self.is_asleep() {
                report.steps_skipped += 1;
                continue;
            }
            self.step();
            on_step(self);
            report.steps_simulated += 1;
            report.settle_steps += 1;
        }
        report.final_max_speed = self.max_speed();
        report.settled = self.is_asleep();
        Ok(report)
    }

    /// The picker height at which picker `k`'s lowest grasped particle sits `place_clearance`
    /// above the surface under `place` (the top of the cloth there plus one layer, or the
    /// table), never above `carry_z`.
    fn drop_height(&self, k: usize, place: Point3<f32>, carry_z: f32) -> f32 {
        let p = &self.params;
        let offsets = self.grasp_offsets(k);
        let Some(lowest) = offsets.iter().map(|(_, o)| o[2]).reduce(f32::min) else {
            return place.z.min(carry_z);
        };
        let reach = p.picker_radius + crate::PARTICLE_RADIUS + self.mesh.spacing;
        let grasped: Vec<(usize, [f32; 4])> =
            offsets.iter().map(|&(g, _)| (g as usize, self.x[g as usize])).collect();
        // Cloth hanging from the grasp lies under the place point too, and taking it for the
        // surface left the grasp 7.5 cm up. A particle belongs to another layer when it lies
        // closer to every grasped particle than half their distance along the cloth.
        let another_layer = |i: usize, xi: &[f32; 4]| {
            grasped.iter().all(|&(g, xg)| {
                let d = [xi[0] - xg[0], xi[1] - xg[1], xi[2] - xg[2]];
                4.0 * (d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
                    < self.mesh.rest_distance_squared(i, g)
            })
        };
        let mut surface = place.z + p.table_offset;
        for (i, xi) in self.x.iter().enumerate() {
            let (dx, dy) = (xi[0] - place.x, xi[1] - place.y);
            if xi[3] > 0.0 && dx * dx + dy * dy <= reach * reach && another_layer(i, xi) {
                surface = surface.max(xi[2] + p.collision_distance);
            }
        }
        (surface + p.place_clearance - lowest).min(carry_z)
    }

    /// Moves the pickers in straight lines to `targets` at most `picker_step` per step.
    fn move_pickers(
        &mut self,
        targets: &[Point3<f32>],
        motion: Motion,
        report: &mut PickPlaceReport,
        on_step: &mut impl FnMut(&ClothSim),
    ) -> Result<(), SimError> {
        let starts: Vec<_> =
            (0..targets.len()).map(|k| self.picker_position(k)).collect::<Result<_, _>>()?;
        let longest =
            starts.iter().zip(targets).map(|(s, t)| (t - s).norm()).fold(0.0f32, f32::max);
        let n = (longest / self.params.picker_step).ceil() as usize;
        for s in 1..=n {
            let t = s as f32 / n as f32;
            for (k, (a, b)) in starts.iter().zip(targets).enumerate() {
                let q = if s == n { *b } else { a + (b - a) * t };
                if motion == Motion::SkipWhileAsleep && self.is_asleep() {
                    self.set_picker_position(k, q)?;
                } else {
                    self.move_picker(k, q)?;
                }
            }
            if motion == Motion::SkipWhileAsleep && self.is_asleep() {
                report.steps_skipped += 1;
            } else {
                self.step();
                on_step(self);
                report.steps_simulated += 1;
            }
        }
        Ok(())
    }
}
