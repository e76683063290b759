//! `clothcorr demo`: the main job for a new user. Runs FFAN with the shipped weights (its best
//! folding setting on `fold-aligned`, the default on `smooth-crumpled`, or `--policy` on both)
//! on a few cases of each, prints the metrics and
//! writes pictures to `out/demo/`.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use clothcorr_tasks::EpisodeOptions;
use clothcorr_vision::{PinholeCamera, save_episode_gif};

#[derive(Args)]
pub struct DemoArgs {
    /// Cases per suite.
    #[arg(long, default_value_t = 4)]
    pub cases: usize,
    /// The policy for both suites (default: FFAN with the shipped weights, the preset
    /// `ffan-best` on `fold-aligned` and `ffan` on `smooth-crumpled`): a preset, a TOML file or a
    /// compact label.
    #[arg(long)]
    pub policy: Option<String>,
    /// Overrides of the policy's keys, `key=value` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Folder for the pictures: a PNG grid and a GIF per suite.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Folder the suites are cached in.
    #[arg(long, default_value = "data/suites")]
    pub data: PathBuf,
}

pub fn run(args: DemoArgs) -> anyhow::Result<()> {
    let camera = PinholeCamera::fabricflownet();
    for (name, default) in [
        ("fold-aligned", clothcorr_policies::DEMO_FOLD_POLICY),
        ("smooth-crumpled", clothcorr_policies::DEMO_POLICY),
    ] {
        let policy =
            super::policy::resolve_args(args.policy.as_deref().unwrap_or(default), &args.set)?;
        let suite = super::suite::load(&args.data, name)?;
        let options =
            EpisodeOptions { keep_states: true, camera: camera.clone(), ..Default::default() };
        let eval = super::eval::run_policy(&suite, &policy.config, &options, Some(args.cases))?;
        super::eval::print_table(&eval, true);
        let grid = args.out.join(format!("{name}.png"));
        super::eval::write_picture(&grid, &suite, &eval, args.cases)?;
        let gif = args.out.join(format!("{name}_{}.gif", suite.cases[0].id));
        save_episode_gif(&gif, &camera, &suite.mesh, &eval.episodes[0].states, 700)
            .with_context(|| format!("writing {}", gif.display()))?;
        println!(
            "wrote {} (rows: start with actions | goal | achieved) and {}\n",
            grid.display(),
            gif.display()
        );
    }
    Ok(())
}
