//! The policies of clothcorr, each a [`clothcorr_tasks::Policy`], with their typed
//! configurations ([`config`]) and the shipped presets:
//!
//! - [`ffan`] (`ffan`, `ffan-best`, …): FabricFlowAlignNet, thesis ch. 4, on the simulator's
//!   particles, and on what a camera sees ([`ffan::visible`], `ffan-corrnet`);
//! - [`hac`] (`hac-fold-gt`, `hac-smooth-none`, …): HAC-Cloth, thesis ch. 5, hybrid
//!   actor-critic maps over the camera's visible cloud;
//! - [`OracleFlow`] (`oracle-flow`): given the ground-truth flow (goal − current, per particle),
//!   picks the way FabricFlowNet/FFAN would and places each pick at pick + flow;
//! - [`OracleReplay`] (`oracle-replay`): replays the actions that made the goal;
//! - [`RandomPolicy`] (`random`): a seeded random pick-and-place, the floor.
//!
//! A new method is a module here (`hac/`, `ffn/`, `vcd/`), a variant of [`PolicyConfig`] with its
//! options struct, a preset in `presets.toml`, and an arm of [`make_policy`]; its training
//! loops go in `clothcorr-train`, its networks in `clothcorr-nets` (ARCHITECTURE.md).
//!
//! ```no_run
//! let resolved = clothcorr_policies::config::resolve("ffan-best", &["bank-k=8".into()])?;
//! println!("{}", resolved.config.label()); // ffan:picks=bank,pass2=aligned,bank-k=8,snap=50
//! let policy = clothcorr_policies::make_policy(&resolved.config)?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod config;
mod error;
pub mod ffan;
pub mod hac;
mod oracle;
mod random;

pub use config::{ConfigError, PolicyConfig};
pub use error::PolicyError;
pub use oracle::{OracleFlow, OracleFlowParams, OracleReplay, longest_flow_apart};
pub use random::RandomPolicy;

use clothcorr_tasks::{Policy, TaskError};

/// The preset `clothcorr demo` smooths with: the default FFAN with the weights shipped in
/// `models/` (estimated flow; `oracle-flow` does better but reads the ground truth).
pub const DEMO_POLICY: &str = "ffan";

/// The preset `clothcorr demo` folds with: FFAN's best setting on `fold-val` (the aligned-goal
/// flow net, small alignments skipped, picks and places from the pick bank). Smoothing keeps
/// [`DEMO_POLICY`], since this setting's flow net was trained on folds and takes no action
/// towards a flat goal.
pub const DEMO_FOLD_POLICY: &str = "ffan-best";

/// A fresh policy as `config` describes it, called by its compact label.
pub fn make_policy(config: &PolicyConfig) -> Result<Box<dyn Policy>, TaskError> {
    let policy: Box<dyn Policy> = match config {
        PolicyConfig::Ffan(c) if c.flow == config::FlowSource::Corrnet => {
            Box::new(ffan::visible::make_visible_ffan(c)?)
        }
        PolicyConfig::Ffan(c) => Box::new(ffan::make_ffan(c)?),
        PolicyConfig::Hac(c) => Box::new(hac::make_hac(c, &config.label())?),
        PolicyConfig::OracleFlow(c) => Box::new(OracleFlow::new(c.params())),
        PolicyConfig::OracleReplay(_) => Box::new(OracleReplay),
        PolicyConfig::Random(_) => Box::new(RandomPolicy::new(0)),
    };
    let label = config.label();
    Ok(if policy.name() == label { policy } else { Box::new(Labelled { label, inner: policy }) })
}

/// A policy called by its configuration's label where its own name is shorter (an oracle with
/// non-default settings).
struct Labelled {
    label: String,
    inner: Box<dyn Policy>,
}

impl Policy for Labelled {
    fn name(&self) -> &str {
        &self.label
    }

    fn reset(&mut self, seed: u64) {
        self.inner.reset(seed);
    }

    fn act(
        &mut self,
        obs: &clothcorr_tasks::Observation<'_>,
    ) -> Result<clothcorr_tasks::Decision, TaskError> {
        self.inner.act(obs)
    }

    fn privileges(&self) -> Vec<clothcorr_tasks::Privilege> {
        self.inner.privileges()
    }
}
