//! Policies of clothcorr, each a [`clothcorr_tasks::Policy`]:
//!
//! - [`OracleFlow`] (`oracle-flow`): given the ground-truth flow (goal − current, per particle),
//!   picks the way FabricFlowNet/FFAN would and places each pick at pick + flow;
//! - [`OracleReplay`] (`oracle-replay`): replays the actions that made the goal;
//! - [`RandomPolicy`] (`random`): a seeded random pick-and-place, the floor.
//!
//! [`make_policy`] builds one by name; [`DEMO_FOLD_POLICY`] and [`DEMO_POLICY`] are what
//! `clothcorr demo` runs on its folding and smoothing cases.

pub mod ffan;
mod oracle;
mod random;
pub mod train;

pub use oracle::{OracleFlow, OracleFlowParams, OracleReplay, longest_flow_apart};
pub use random::RandomPolicy;

use clothcorr_tasks::{Policy, TaskError};

/// The policy names [`make_policy`] knows.
pub const POLICY_NAMES: [&str; 4] = ["ffan", "oracle-flow", "oracle-replay", "random"];

/// The policy `clothcorr demo` smooths with: the default FFAN with the weights shipped in
/// `models/` (estimated flow; `oracle-flow` does better but reads the ground truth).
pub const DEMO_POLICY: &str = "ffan";

/// What `clothcorr demo` folds with: FFAN's best setting on `fold-aligned` (the aligned-goal
/// flow net, small alignments skipped, picks and places from the pick bank; README, Session
/// 10). Smoothing keeps [`DEMO_POLICY`], since this setting's flow net was trained on folds and
/// takes no action towards a flat goal.
pub const DEMO_FOLD_POLICY: &str = "ffan:pass2=aligned,snap=50,picks=bank";

/// A fresh policy called `name`.
pub fn make_policy(name: &str) -> Result<Box<dyn Policy>, TaskError> {
    Ok(match name {
        "oracle-flow" => Box::new(OracleFlow::new(OracleFlowParams::default())),
        "oracle-replay" => Box::new(OracleReplay),
        "random" => Box::new(RandomPolicy::new(0)),
        // `ffan` or `ffan:flow=gt,iters=K,align=off` (see `ffan::FfanSpec`).
        ffan_name if ffan_name == "ffan" || ffan_name.starts_with("ffan:") => {
            Box::new(ffan::make_ffan(ffan_name)?)
        }
        _ => {
            return Err(TaskError::Policy {
                policy: name.to_owned(),
                problem: format!("no such policy; the policies are {}", POLICY_NAMES.join(", ")),
            });
        }
    })
}
