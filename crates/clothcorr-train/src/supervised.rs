//! The supervised training loop every trainer shares: seeded batches, the learning-rate
//! schedule, the finite-loss check, the running mean of the training loss, validation and
//! checkpoints at a fixed cadence, the loss curve, resume and progress reports.
//!
//! A trainer says only what is its own ([`SupervisedTask`]): its network(s), how a batch is
//! assembled and scored, how it is validated and where its weights go. Keeping the rest here
//! is what makes every trainer's files, curves and resumes read the same.

use std::ops::Range;
use std::path::{Path, PathBuf};
use std::time::Instant;

use clothcorr_tasks::FoldData;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::checkpoint::{
    drop_previous_weights, keep_previous_weights, record_checkpoint, restore_checkpoint_weights,
    resume_or_start, weights_crc,
};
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
    /// The weight files [`SupervisedTask::save`] writes. A checkpoint keeps each one's previous
    /// version (`FILE.prev`, a hard link) until the state that counts the new one's steps is
    /// written, and the state records each file's CRC-32; so a run killed between the weights
    /// and the state resumes from the previous checkpoint's weights, the pair that matches.
    /// Empty: no such pairing (weights and state may then disagree after such a kill).
    pub weights: Vec<PathBuf>,
}

impl<'a> SupervisedRun<'a> {
    /// A run on fold data, split by [`FoldData::split`] at [`TrainConfig::val_fraction`].
    pub fn fold(data: &'a FoldData, out: &'a Path, name: &'a str, config: &'a TrainConfig) -> Self {
        let (train, val) = data.split(config.val_fraction);
        Self { out, name, config, data: &data.dir, train, val, weights: Vec::new() }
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
/// every step. Returns the final state, or [`TrainError::Cancelled`] when
/// [`TrainConfig::cancel`] is set before a step.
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
    // The temporary files a killed run's writes left (only ours, of writers that are gone).
    for path in clothcorr_io::remove_stale_temps(run.out).map_err(write_err(run.out))? {
        tracing::warn!("removed {}, the temporary file of a write cut short", path.display());
    }
    let [_, state_path, csv_path, png_path] = run_files(run.out, name);
    let mut state = resume_or_start(&state_path, config, run.data, run.train.len(), run.val.len())?;
    // The weights that go with the state: a kill between a checkpoint's two writes leaves the
    // newer weights beside the older state.
    restore_checkpoint_weights(&state, &run.weights, &state_path)?;
    let val = run.val.clone().take(config.val_samples).collect();
    let mut task = start(&TaskStart { resumed: state.step > 0, train: run.train.clone(), val })?;
    let started = Instant::now();
    let base_seconds = state.seconds;
    let (mut sum, mut count) = (0.0f64, 0usize);
    while state.step < config.steps {
        // A stop request abandons the steps since the last checkpoint: what is on disk is a
        // whole checkpoint, and a rerun resumes from it.
        config.cancel.check()?;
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
            keep_previous_weights(&run.weights)?;
            task.save()?;
            state.weights_crc = weights_crc(&run.weights)?;
            record_checkpoint(name, &mut state, row, &state_path, &csv_path, &png_path)?;
            drop_previous_weights(&run.weights)?;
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

#[cfg(test)]
mod tests {
    use std::cell::RefCell;
    use std::path::PathBuf;

    use super::*;

    /// What a task was asked to do, in order.
    #[derive(Debug, PartialEq)]
    enum Call {
        Start { resumed: bool, val: Vec<usize> },
        Step { batch: Vec<usize>, lr: f64 },
        Validate,
        Save,
    }

    /// A task without a network: its `k`-th step (from 1, over resumes) has loss `k`, or NaN
    /// at step `nan_at`.
    struct Counting<'a> {
        calls: &'a RefCell<Vec<Call>>,
        done: usize,
        nan_at: Option<usize>,
        /// Where `save` writes the steps done.
        weights: PathBuf,
    }

    impl SupervisedTask for Counting<'_> {
        fn step(&mut self, batch: &[usize], lr: f64) -> Result<f64, TrainError> {
            self.calls.borrow_mut().push(Call::Step { batch: batch.to_vec(), lr });
            self.done += 1;
            Ok(if self.nan_at == Some(self.done) { f64::NAN } else { self.done as f64 })
        }
        fn validate(&mut self) -> Result<(f64, f64), TrainError> {
            self.calls.borrow_mut().push(Call::Validate);
            Ok((0.5, self.done as f64))
        }
        fn save(&self) -> Result<(), TrainError> {
            self.calls.borrow_mut().push(Call::Save);
            let text = self.done.to_string();
            clothcorr_io::write_atomic(&self.weights, |f| {
                std::io::Write::write_all(f, text.as_bytes())
            })
            .map_err(crate::write_err(&self.weights))
        }
    }

    fn run<'a>(out: &'a Path, config: &'a TrainConfig) -> SupervisedRun<'a> {
        SupervisedRun {
            out,
            name: "fake",
            config,
            data: Path::new("/data"),
            train: 0..8,
            val: 8..12,
            weights: vec![out.join("fake.safetensors")],
        }
    }

    /// Trains `config` into `out` with a [`Counting`] task that has done `done` steps.
    fn train(
        out: &Path,
        config: &TrainConfig,
        done: usize,
        nan_at: Option<usize>,
    ) -> (Result<TrainState, TrainError>, Vec<Call>, Vec<Progress>) {
        let calls = RefCell::new(Vec::new());
        let mut progress = Vec::new();
        let result = train_supervised(
            &run(out, config),
            |s| {
                calls.borrow_mut().push(Call::Start { resumed: s.resumed, val: s.val.clone() });
                Ok(Counting { calls: &calls, done, nan_at, weights: out.join("fake.safetensors") })
            },
            &mut |p| progress.push(Progress { ..*p }),
        );
        (result, calls.into_inner(), progress)
    }

    #[test]
    fn the_loop_checkpoints_on_its_cadence_and_a_resume_goes_on_where_it_stopped() {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("run");
        let config = TrainConfig {
            steps: 5,
            batch: 3,
            checkpoint_every: 2,
            val_samples: 2,
            lr_end: Some(1e-4),
            seed: 3,
            ..Default::default()
        };
        let (state, calls, progress) = train(&out, &config, 0, None);
        let state = state.unwrap();
        assert_eq!(calls[0], Call::Start { resumed: false, val: vec![8, 9] });
        let mut want = Vec::new();
        for s in 0..5 {
            let batch = step_samples(3, s, 3, &(0..8));
            want.push(Call::Step { batch, lr: config.learning_rate(s) });
            if s + 1 == 2 || s + 1 == 4 || s + 1 == 5 {
                want.extend([Call::Validate, Call::Save]);
            }
        }
        assert_eq!(calls[1..], want[..]);
        // Each row's training loss is the mean of the steps since the previous row.
        let rows: Vec<[f64; 4]> =
            state.curve.iter().map(|r| [r.step as f64, r.train, r.val, r.val_mm]).collect();
        assert_eq!(rows, [[2.0, 1.5, 0.5, 2.0], [4.0, 3.5, 0.5, 4.0], [5.0, 5.0, 0.5, 5.0]]);
        assert_eq!((state.step, state.train_samples, state.val_samples), (5, 8, 4));
        assert_eq!(state.data, PathBuf::from("/data"));
        let steps: Vec<(usize, f64, bool)> =
            progress.iter().map(|p| (p.step, p.loss, p.last.is_some())).collect();
        let every = [(1, 1., false), (2, 2., true), (3, 3., false), (4, 4., true), (5, 5., true)];
        assert_eq!(steps, every);
        let [_, state_path, csv, png] = run_files(&out, "fake");
        assert!(png.is_file());
        let text = std::fs::read_to_string(&csv).unwrap();
        assert_eq!(text.lines().count(), 4, "{text}");
        assert!(text.starts_with("step,train_loss,val_loss,val_mm,seconds\n2,1.500000e0,"));

        // Resumed to 7 steps: the task loads its weights and steps 5 and 6 draw what an
        // uninterrupted run would.
        let more = TrainConfig { steps: 7, ..config.clone() };
        let (state, calls, _) = train(&out, &more, 5, None);
        let state = state.unwrap();
        assert_eq!(calls[0], Call::Start { resumed: true, val: vec![8, 9] });
        let batches: Vec<&Call> = calls.iter().filter(|c| matches!(c, Call::Step { .. })).collect();
        assert_eq!(batches.len(), 2);
        let Call::Step { batch, .. } = batches[0] else { unreachable!() };
        assert_eq!(*batch, step_samples(3, 5, 3, &(0..8)));
        assert_eq!(state.curve.iter().map(|r| r.step).collect::<Vec<_>>(), [2, 4, 5, 6, 7]);
        assert_eq!(load_state_steps(&state_path), 7);

        // Other settings into the same folder are refused before the task is built.
        let other = TrainConfig { seed: 4, ..more.clone() };
        let (result, calls, _) = train(&out, &other, 7, None);
        assert!(matches!(result, Err(TrainError::Checkpoint { .. })), "{result:?}");
        assert!(calls.is_empty());
        // As is a name that would not be a file name.
        let bad = SupervisedRun { name: "../x", ..run(&out, &more) };
        let refused =
            train_supervised(&bad, |_| -> Result<Counting, _> { unreachable!() }, &mut |_| ());
        assert!(matches!(refused, Err(TrainError::Config(_))));
    }

    #[test]
    fn a_loss_that_is_not_finite_stops_the_run_before_its_checkpoint() {
        let tmp = tempfile::tempdir().unwrap();
        let config =
            TrainConfig { steps: 6, checkpoint_every: 2, val_samples: 1, ..Default::default() };
        let (result, calls, progress) = train(tmp.path(), &config, 0, Some(4));
        let err = result.unwrap_err().to_string();
        assert!(err.contains("NaN at step 3") && err.contains("--lr"), "{err}");
        // The checkpoint at step 2 was written, that of step 4 never.
        assert_eq!(calls.iter().filter(|c| **c == Call::Save).count(), 1);
        assert_eq!(progress.len(), 3);
        assert_eq!(load_state_steps(&run_files(tmp.path(), "fake")[1]), 2);
    }

    /// The reliability issue's "killing the long jobs": a kill after a checkpoint's weights
    /// and before its state left the newer weights beside the older state, and the resume
    /// trained on from the state's step with them.
    #[test]
    fn a_kill_between_the_weights_and_the_state_resumes_from_the_pair_that_matches() {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("run");
        let config =
            TrainConfig { steps: 2, checkpoint_every: 2, val_samples: 1, ..Default::default() };
        train(&out, &config, 0, None).0.unwrap();
        let w = out.join("fake.safetensors");
        let prev = out.join("fake.safetensors.prev");
        assert_eq!(std::fs::read_to_string(&w).unwrap(), "2");
        assert!(!prev.exists(), "the previous weights are dropped once the state is written");
        // What such a kill leaves: step 4's weights, the link to step 2's, step 2's state.
        // (The new weights replace the file, as the atomic write's rename does, so the link
        // keeps the old bytes.)
        std::fs::hard_link(&w, &prev).unwrap();
        std::fs::remove_file(&w).unwrap();
        std::fs::write(&w, "4").unwrap();
        // The resume (nothing to do at 2 steps) puts step 2's weights back.
        let (state, calls, _) = train(&out, &config, 2, None);
        assert_eq!(state.unwrap().step, 2);
        assert!(!calls.contains(&Call::Save));
        assert_eq!(std::fs::read_to_string(&w).unwrap(), "2");
        assert!(!prev.exists());
        // Weights that match neither, with no copy left: an error, not a silent mix.
        std::fs::write(&w, "9").unwrap();
        let (result, _, _) = train(&out, &config, 2, None);
        let err = result.unwrap_err().to_string();
        assert!(err.contains("not the weights of step 2"), "{err}");
    }

    #[test]
    fn a_stop_request_ends_the_run_before_the_next_step_with_the_last_checkpoint_on_disk() {
        let tmp = tempfile::tempdir().unwrap();
        let cancel = clothcorr_io::Cancel::new();
        let config = TrainConfig {
            steps: 6,
            checkpoint_every: 2,
            val_samples: 1,
            cancel: cancel.clone(),
            ..Default::default()
        };
        let calls = RefCell::new(Vec::new());
        let out = tmp.path();
        let result = train_supervised(
            &run(out, &config),
            |_| {
                Ok(Counting {
                    calls: &calls,
                    done: 0,
                    nan_at: None,
                    weights: out.join("fake.safetensors"),
                })
            },
            &mut |p| {
                if p.step == 3 {
                    cancel.cancel();
                }
            },
        );
        assert!(matches!(result, Err(TrainError::Cancelled(_))), "{result:?}");
        // Step 4 was never taken; step 3 is abandoned, the checkpoint of step 2 stays.
        assert_eq!(calls.borrow().iter().filter(|c| matches!(c, Call::Step { .. })).count(), 3);
        assert_eq!(load_state_steps(&run_files(out, "fake")[1]), 2);
        assert_eq!(std::fs::read_to_string(out.join("fake.safetensors")).unwrap(), "2");
    }

    fn load_state_steps(path: &Path) -> usize {
        let state: TrainState =
            serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        state.step
    }
}
