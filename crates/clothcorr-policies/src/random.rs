use clothcorr_sim::{Arm, PickPlace};
use clothcorr_tasks::{Decision, Observation, Policy, Privilege, TaskError};
use nalgebra::Point3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Half the side of the square (centred at the origin) random places are drawn from, m: what the
/// FabricFlowNet camera (0.65 m up, 45°) sees of the table.
pub const RANDOM_PLACE_HALF_SIDE: f32 = 0.25;

/// A seeded random pick-and-place: one or two arms (50 % each), each picking a uniformly drawn
/// particle where it is and placing it at a uniform point of the camera's view of the table.
#[derive(Debug, Clone)]
pub struct RandomPolicy {
    rng: ChaCha8Rng,
}

impl RandomPolicy {
    /// A policy whose first episode draws from `seed` (each [`Policy::reset`] reseeds it).
    pub fn new(seed: u64) -> Self {
        Self { rng: ChaCha8Rng::seed_from_u64(seed) }
    }
}

impl Policy for RandomPolicy {
    fn name(&self) -> &str {
        "random"
    }

    fn reset(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
    }

    /// It picks a uniformly drawn particle where it lies.
    fn privileges(&self) -> Vec<Privilege> {
        vec![Privilege::FullState]
    }

    fn act(&mut self, obs: &Observation<'_>) -> Result<Decision, TaskError> {
        let n = obs.privileged.state.positions.len();
        if n == 0 {
            return Err(TaskError::Empty { what: "observed state" });
        }
        let arms = if self.rng.random_bool(0.5) { 1 } else { 2 };
        let h = RANDOM_PLACE_HALF_SIDE;
        let arms = (0..arms)
            .map(|_| {
                let pick = obs.privileged.state.positions[self.rng.random_range(0..n)];
                let place =
                    Point3::new(self.rng.random_range(-h..h), self.rng.random_range(-h..h), 0.0);
                Arm { pick, place }
            })
            .collect();
        Ok(Decision::Act(PickPlace { arms }))
    }
}
