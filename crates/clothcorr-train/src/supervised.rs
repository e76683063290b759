//! The supervised training loop's pieces.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::LossRow;

/// What a training run reports per step (for a progress bar).
pub struct Progress {
    pub step: usize,
    pub steps: usize,
    pub loss: f64,
    pub last: Option<LossRow>,
}

/// The samples of step `step`: drawn from `range` by a generator seeded by (seed, step).
pub(crate) fn step_samples(
    seed: u64,
    step: usize,
    batch: usize,
    range: &std::ops::Range<usize>,
) -> Vec<usize> {
    let mut rng =
        ChaCha8Rng::seed_from_u64(seed ^ (step as u64 + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15));
    (0..batch).map(|_| rng.random_range(range.clone())).collect()
}
