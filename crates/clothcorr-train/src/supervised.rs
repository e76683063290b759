//! The supervised training loop every trainer shares: seeded batches, the learning-rate
//! schedule, the finite-loss check, the running mean of the training loss, validation and
//! checkpoints at a fixed cadence, the loss curve, resume and progress reports.
//!
//! A trainer says only what is its own ([`SupervisedTask`]): its network(s), how a batch is
//! assembled and scored, how it is validated and where its weights go. Keeping the rest here
//! is what makes every trainer's files, curves and resumes read the same.

use std::ops::Range;
use std::path::Path;
use std::time::Instant;

use clothcorr_tasks::FoldData;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::checkpoint::{record_checkpoint, resume_or_start};
use crate::{LossRow, TrainConfig, TrainError, TrainState, run_files, write_err};

/// A network, or networks trained together, as [`train_supervised`] drives it.
pub trait SupervisedTask {
    /// One optimiser step on the samples `batch` at `learning_rate`; returns the batch's
    /// training loss. The loop stops the run with an error when it is not finite, before
    /// anything more is saved, so the weights on disk stay those of the last checkpoint.
    fn step(&mut self, batch: &[usize], learning_rate: f64) -> Result<f64, TrainError>;

    /// The validation loss and score in mm ([`LossRow::val`], [`LossRow::val_mm`]) on the
    /// samples [`TaskStart::val`].
    fn validate(&mut self) -> Result<(f64, f64), TrainError>;

    /// Writes the current weights where a resumed run will load them; called at each
    /// checkpoint before the state that counts their steps.
    fn save(&self) -> Result<(), TrainError>;
}

/// What a run of [`train_supervised`] is: its files, its settings and the samples it draws.
pub struct SupervisedRun<'a> {
    /// Folder of the run's files (made when missing).
    pub out: &'a Path,
    /// Names the state, CSV and PNG files ([`run_files`]) and the log lines; letters, digits,
    /// `_` and `-` only.
    pub name: &'a str,
    /// The settings, stored in the state: a resume with other settings (but `steps`) is refused.
    pub config: &'a TrainConfig,
    /// The dataset's folder, stored in the state: a resume on other data is refused.
    pub data: &'a Path,
    /// The samples batches are drawn from.
    pub train: Range<usize>,
    /// The held-out samples; validation scores the first [`TrainConfig::val_samples`].
    pub val: Range<usize>,
}

impl<'a> SupervisedRun<'a> {
    /// A run on fold data, split by [`FoldData::split`] at [`TrainConfig::val_fraction`].
    pub fn fold(data: &'a FoldData, out: &'a Path, name: &'a str, config: &'a TrainConfig) -> Self {
        let (train, val) = data.split(config.val_fraction);
        Self { out, name, config, data: &data.dir, train, val }
    }
}

/// What [`train_supervised`] tells a task as it builds it.
pub struct TaskStart {
    /// A checkpoint is resumed: the task loads the weights it saved there (a fresh run
    /// initialises them, seeded, or from `--init`).
    pub resumed: bool,
    /// The samples batches are drawn from ([`SupervisedRun::train`]).
    pub train: Range<usize>,
    /// The samples validation scores.
    pub val: Vec<usize>,
}

/// What a training run reports per step (for a progress bar).
pub struct Progress {
    /// Steps done, this one included.
    pub step: usize,
    /// Steps the run goes to ([`TrainConfig::steps`]).
    pub steps: usize,
    /// This step's training loss.
    pub loss: f64,
    /// The checkpoint's row when this step wrote one.
    pub last: Option<LossRow>,
}

/// Runs `run` to [`TrainConfig::steps`]: resumes its state when there is one, builds the task
/// with `start`, then steps it on seeded batches, validating, saving and recording a row of
/// the curve every [`TrainConfig::checkpoint_every`] steps and at the last; `on_step` hears of
/// every step. Returns the final state.
pub fn train_supervised<T: SupervisedTask>(
    run: &SupervisedRun<'_>,
    start: impl FnOnce(&TaskStart) -> Result<T, TrainError>,
    on_step: &mut dyn FnMut(&Progress),
) -> Result<TrainState, TrainError> {
    let (config, name) = (run.config, run.name);
    config.validate()?;
    if name.is_empty() || !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-') {
        return Err(TrainError::Config(format!(
            "run name `{name}`: use letters, digits, `_` and `-` only (it names the files)"
        )));
    }
    std::fs::create_dir_all(run.out).map_err(write_err(run.out))?;
    let [_, state_path, csv_path, png_path] = run_files(run.out, name);
    let mut state = resume_or_start(&state_path, config, run.data, run.train.len(), run.val.len())?;
    let val = run.val.clone().take(config.val_samples).collect();
    let mut task = start(&TaskStart { resumed: state.step > 0, train: run.train.clone(), val })?;
    let started = Instant::now();
    let base_seconds = state.seconds;
    let (mut sum, mut count) = (0.0f64, 0usize);
    while state.step < config.steps {
        let batch = step_samples(config.seed, state.step, config.batch, &run.train);
        let loss = task.step(&batch, config.learning_rate(state.step))?;
        if !loss.is_finite() {
            return Err(TrainError::Config(format!(
                "the loss became {loss} at step {}; lower --lr",
                state.step
            )));
        }
        state.step += 1;
        sum += loss;
        count += 1;
        let mut last = None;
        if state.step % config.checkpoint_every == 0 || state.step == config.steps {
            let (val, val_mm) = task.validate()?;
            let row = LossRow {
                step: state.step,
                train: sum / count.max(1) as f64,
                val,
                val_mm,
                seconds: base_seconds + started.elapsed().as_secs_f64(),
            };
            (sum, count) = (0.0, 0);
            task.save()?;
            record_checkpoint(name, &mut state, row, &state_path, &csv_path, &png_path)?;
            last = Some(row);
        }
        on_step(&Progress { step: state.step, steps: config.steps, loss, last });
    }
    Ok(state)
}

/// The samples of step `step`: drawn from `range` by a generator seeded by (seed, step), so a
/// resumed run draws what an uninterrupted one would.
fn step_samples(seed: u64, step: usize, batch: usize, range: &Range<usize>) -> Vec<usize> {
    let mut rng =
        ChaCha8Rng::seed_from_u64(seed ^ (step as u64 + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15));
    (0..batch).map(|_| rng.random_range(range.clone())).collect()
}
