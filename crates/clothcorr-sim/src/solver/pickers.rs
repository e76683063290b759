//! The pickers: where they are and where they go, grasping and releasing particles, and the
//! grasped particles' kinematic motion with them.

use nalgebra::Point3;
use wide::f32x4;

use super::{ClothSim, MAX_PICKERS, norm_sq};
use crate::{PARTICLE_RADIUS, SimError};

/// A picker (robot arm) and the particles it holds.
#[derive(Debug, Clone, Default)]
pub(super) struct Picker {
    /// Where the picker is.
    pub(super) position: Point3<f32>,
    /// Where the picker will be at the end of the next step.
    pub(super) target: Point3<f32>,
    /// Grasped particles with their offset from the picker at the grasp.
    pub(super) grasped: Vec<(u32, [f32; 3])>,
    /// The grasped particle the long-range attachments hang from.
    pub(super) anchor: Option<u32>,
    /// Squared rest distance of every particle from `anchor` (filled when it is set): the
    /// attachments need it every substep, and two divisions per particle cost more than the
    /// rest of their work.
    pub(super) anchor_rest2: Vec<f32>,
}

impl ClothSim {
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

    /// Puts the grasped particles at their offsets from the pickers (at `pickers_now` in this
    /// substep); with `check`, widens the displacement box `lo`, `hi` by theirs (see
    /// [`predict`](Self::predict)).
    #[inline(always)]
    pub(super) fn place_grasped(
        &mut self,
        pickers_now: &[Point3<f32>; MAX_PICKERS],
        check: bool,
        lo: &mut f32x4,
        hi: &mut f32x4,
    ) {
        for (picker, now) in self.pickers.iter().zip(pickers_now) {
            for &(i, off) in &picker.grasped {
                let xi = &mut self.x[i as usize];
                xi[0] = now.x + off[0];
                xi[1] = now.y + off[1];
                xi[2] = now.z + off[2];
                if check {
                    let d = f32x4::from(*xi) - f32x4::from(self.x_at_build[i as usize]);
                    *lo = lo.fast_min(d);
                    *hi = hi.fast_max(d);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{SimParams, TowelParams};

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
