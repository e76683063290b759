//! The settings of a training run.

use std::path::PathBuf;

use clothcorr_io::Cancel;
use serde::{Deserialize, Serialize};

use crate::TrainError;

/// Settings of a training run (stored with every checkpoint).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Total optimiser steps (a resumed run stops here too).
    pub steps: usize,
    /// Samples per step.
    pub batch: usize,
    /// Adam learning rate (thesis: 1e-3).
    pub lr: f64,
    /// Learning rate at the last step: the rate falls from `lr` to this along a half cosine
    /// (`None`: constant `lr`, the thesis). A run's checkpoint states without it read as `None`.
    #[serde(default)]
    pub lr_end: Option<f64>,
    /// Loss weight of the ground-truth pick particles relative to the others.
    pub pick_weight: f32,
    /// Share of the samples held out for validation (the last ones).
    pub val_fraction: f32,
    /// Validation samples scored at each evaluation (the first of the held-out ones).
    pub val_samples: usize,
    /// Evaluate and write a checkpoint every this many steps.
    pub checkpoint_every: usize,
    /// Seeds the initial weights and every step's batch: the same seed, settings and data give
    /// the same weights.
    pub seed: u64,
    /// Use at most this many samples of the dataset.
    pub limit: Option<usize>,
    /// Flow net only: when the observation looks the same under some of the towel's grid
    /// symmetries (the flat towel: all 8), take as the target the relabelled ground-truth flow
    /// closest to the prediction ([`SYMMETRY_TOLERANCE_M`]). Off (the thesis, and runs saved
    /// before the field): always the flow of the generator's labels, which for a flat towel and
    /// a turned goal is one of several flows the inputs cannot tell apart.
    ///
    /// [`SYMMETRY_TOLERANCE_M`]: crate::SYMMETRY_TOLERANCE_M
    #[serde(default)]
    pub symmetric_flow: bool,
    /// Pick nets only: the flow network whose estimate (FFAN's pipeline: K = 1, RANSAC
    /// alignment) the pick nets are trained on, so that they learn the flow they will be given;
    /// `None`: the ground truth (the thesis).
    #[serde(default)]
    pub flow_net: Option<PathBuf>,
    /// Pick nets only: two more input channels from the goal cloud ([`goal_layer_channels`]).
    /// Off (the thesis, and runs saved before the field): `[xyz, flow]`.
    ///
    /// [`goal_layer_channels`]: clothcorr_policies::ffan::features::goal_layer_channels
    #[serde(default)]
    pub goal_layers: bool,
    /// Flow net only: start from these weights instead of a seeded initialisation (fine-tuning,
    /// e.g. a decaying learning rate after a constant one); the architecture is the file's,
    /// which must equal the run's. `None` (and runs saved before the field): from scratch.
    #[serde(default)]
    pub init: Option<PathBuf>,
    /// CorrNet and the visible-cloud pick nets: map each training pair (observation, goal, flow
    /// and pick labels together) by one of the
    /// eight turns and mirrors of the plane that keep the towel's axes (drawn per pair and
    /// step), so that a fold of one corner teaches the folds of the other three. Off: the pairs
    /// as generated.
    #[serde(default)]
    pub augment: bool,
    /// Not a setting: the stop request the loop checks before each step ([`Cancel`]); once it
    /// is set the run returns [`TrainError::Cancelled`], its files those of the last
    /// checkpoint. Never stored, and equal to every other, so it does not bar a resume.
    #[serde(skip)]
    pub cancel: Cancel,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            steps: 2000,
            batch: 1,
            lr: 1e-3,
            lr_end: None,
            pick_weight: 10.0,
            val_fraction: 0.1,
            val_samples: 16,
            checkpoint_every: 100,
            seed: 0,
            limit: None,
            symmetric_flow: false,
            flow_net: None,
            goal_layers: false,
            init: None,
            augment: false,
            cancel: Cancel::never(),
        }
    }
}

impl TrainConfig {
    /// The learning rate of step `step` (0-based): `lr`, or the half-cosine decay to `lr_end`.
    pub fn learning_rate(&self, step: usize) -> f64 {
        match self.lr_end {
            None => self.lr,
            Some(end) => {
                let t = step as f64 / self.steps.saturating_sub(1).max(1) as f64;
                end + 0.5 * (self.lr - end) * (1.0 + (std::f64::consts::PI * t.min(1.0)).cos())
            }
        }
    }

    pub(crate) fn validate(&self) -> Result<(), TrainError> {
        let bad = |s: &str| Err(TrainError::Config(s.to_owned()));
        if self.steps == 0 || self.batch == 0 || self.checkpoint_every == 0 || self.val_samples == 0
        {
            return bad(
                "--steps, --batch, --checkpoint-every and --val-samples must be at least 1",
            );
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad("--lr must be finite and positive");
        }
        if let Some(end) = self.lr_end
            && !(end.is_finite() && end > 0.0 && end <= self.lr)
        {
            return bad("--lr-end must be finite, positive and at most --lr");
        }
        if !(self.pick_weight.is_finite() && self.pick_weight >= 1.0) {
            return bad("--pick-weight must be finite and at least 1");
        }
        if !(0.0..0.9).contains(&self.val_fraction) {
            return bad("--val-fraction must be in [0, 0.9)");
        }
        Ok(())
    }
}
