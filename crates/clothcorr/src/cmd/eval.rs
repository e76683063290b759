//! `clothcorr eval --policy P [--set KEY=VALUE ...] --suite S [--horizon H] [--json OUT]`: a
//! policy on a suite.

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;
use clothcorr_policies::PolicyConfig;
use clothcorr_sim::ClothMesh;
use clothcorr_tasks::{EpisodeOptions, Evaluation, Stats, Suite, evaluate};
use clothcorr_vision::{PickPlaceMark, PinholeCamera, ReportRow, render_report, save_png};

#[derive(Args)]
pub struct EvalArgs {
    /// The policy: a preset (`clothcorr policy list`), a TOML file, or a compact label such as
    /// `ffan:pass2=aligned,snap=50` (docs/policies.md).
    #[arg(long)]
    pub policy: String,
    /// Overrides of the policy's keys, `key=value` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// The suite (`clothcorr suite list`).
    #[arg(long, required_unless_present = "goals", conflicts_with = "goals")]
    pub suite: Option<String>,
    /// Instead of a named suite, a folder of your own cases: `ID_start.npz` / `ID_goal.npz`
    /// state files and an optional `goals.toml` (docs/tasks.md; `clothcorr suite export`
    /// writes one).
    #[arg(long, value_name = "DIR")]
    pub goals: Option<PathBuf>,
    /// Most actions per episode (default: the suite's).
    #[arg(long)]
    pub horizon: Option<usize>,
    /// Write the per-case results and summary as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Print one row per case.
    #[arg(long)]
    pub verbose: bool,
    /// Run only the first N cases.
    #[arg(long)]
    pub cases: Option<usize>,
    /// Base seed of the policies' per-episode seeds.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Folder the suites are cached in.
    #[arg(long, default_value = "data/suites")]
    pub data: PathBuf,
    /// Where the PNG grid of observation | goal | achieved goes (default:
    /// out/eval/SUITE_POLICY.png, the policy's label made safe for a file name).
    #[arg(long)]
    pub picture: Option<PathBuf>,
    /// Also write each case's trajectory here as a PNG, one row per case (the first 10): the
    /// start and the state after each action, each with the action taken from it marked, then
    /// the goal (thesis Fig. 5.5).
    #[arg(long)]
    pub trajectory: Option<PathBuf>,
    /// Skip the picture.
    #[arg(long)]
    pub no_picture: bool,
    /// FFAN only: where the flow comes from, `net` (3DFlowNet) or `gt` (ground truth): `--set
    /// flow=F`.
    #[arg(long)]
    pub flow: Option<String>,
    /// FFAN only: passes of iterative flow estimation K (default 1, chosen on validation flow
    /// error; the thesis used 3): `--set iters=K`.
    #[arg(long)]
    pub iters: Option<usize>,
    /// FFAN only: skip the RANSAC alignment of the goal: `--set align=off`.
    #[arg(long)]
    pub no_align: bool,
}

/// `--set` with `--flow F --iters K --no-align` added as `flow=F`, `iters=K`, `align=off`.
fn overrides(args: &EvalArgs) -> Vec<String> {
    let mut set = args.set.clone();
    set.extend(args.flow.iter().map(|f| format!("flow={f}")));
    set.extend(args.iters.iter().map(|k| format!("iters={k}")));
    if args.no_align {
        set.push("align=off".to_owned());
    }
    set
}

/// `label` with every character a file name may not safely hold (`:`, `,`, `=`, `/`, …) made `_`.
pub fn file_safe(label: &str) -> String {
    label
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() || "-_.".contains(c) { c } else { '_' })
        .collect()
}

/// The most actions an episode may be asked for (`--horizon`).
pub const MAX_HORIZON: usize = 1000;

/// Refuses settings that would give an empty or meaningless evaluation, or files of another
/// kind than their name says.
pub fn check_args(args: &EvalArgs) -> anyhow::Result<()> {
    if args.cases == Some(0) {
        anyhow::bail!(
            "--cases 0 evaluates nothing; pass --cases 1 or more, or leave it out for every case"
        );
    }
    if let Some(h) = args.horizon
        && !(1..=MAX_HORIZON).contains(&h)
    {
        anyhow::bail!("--horizon {h}: pass 1 to {MAX_HORIZON} actions per episode");
    }
    for (flag, path) in [("--picture", &args.picture), ("--trajectory", &args.trajectory)] {
        if let Some(path) = path {
            let png = path.extension().is_some_and(|e| e.eq_ignore_ascii_case("png"));
            if !png {
                anyhow::bail!(
                    "{flag} {}: the picture is a PNG; give a path ending in .png",
                    path.display()
                );
            }
        }
    }
    Ok(())
}

pub fn run(args: EvalArgs) -> anyhow::Result<()> {
    check_args(&args)?;
    let policy = super::policy::resolve_args(&args.policy, &overrides(&args))?;
    let suite = match (&args.suite, &args.goals) {
        (_, Some(dir)) => clothcorr_tasks::load_goals_dir(dir)
            .with_context(|| format!("reading the goals folder {}", dir.display()))?,
        (Some(name), None) => super::suite::load(&args.data, name)?,
        (None, None) => anyhow::bail!("pass --suite NAME or --goals DIR"),
    };
    let cancel = super::interrupt::on_sigint();
    // The temporary files of a killed run's writes: the suite cache's, the JSON's, the
    // pictures'.
    let outputs = [args.json.as_ref(), args.picture.as_ref(), args.trajectory.as_ref()];
    let folders = outputs.into_iter().flatten().map(|p| match p.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    });
    let cache = args.suite.as_ref().map(|name| args.data.join(name));
    for dir in folders.chain(cache) {
        super::interrupt::clean_stale_temps(&dir);
    }
    let options = EpisodeOptions {
        horizon: args.horizon,
        seed: args.seed,
        keep_states: args.trajectory.is_some(),
        cancel: cancel.clone(),
        ..Default::default()
    };
    let mut eval = run_policy(&suite, &policy.config, &options, args.cases)?;
    eval.goals_dir = args.goals.as_ref().map(|d| d.display().to_string());
    // Stopped after the last case: still nothing written, as promised.
    cancel.check()?;
    if let Some(path) = &args.trajectory {
        write_trajectories(path, &suite, &eval, 10)?;
        println!("wrote {}", path.display());
    }
    print_table(&eval, args.verbose);
    if let Some(path) = &args.json {
        write_json(path, &eval)?;
        println!("wrote {}", path.display());
    }
    if !args.no_picture {
        let path = args.picture.clone().unwrap_or_else(|| {
            PathBuf::from(format!("out/eval/{}_{}.png", eval.suite, file_safe(&eval.policy)))
        });
        write_picture(&path, &suite, &eval, 10)?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

/// Evaluates the policy `config` describes on `suite`; the result carries the configuration.
pub fn run_policy(
    suite: &Suite,
    config: &PolicyConfig,
    options: &EpisodeOptions,
    cases: Option<usize>,
) -> anyhow::Result<Evaluation> {
    let label = config.label();
    let make = || clothcorr_policies::make_policy(config);
    make().with_context(|| format!("making policy {label}"))?;
    let mut eval = evaluate(suite, &make, options, cases)
        .with_context(|| format!("evaluating {label} on {}", suite.spec.name))?;
    eval.policy_config = Some(serde_json::to_value(config.to_table())?);
    Ok(eval)
}

fn fmt_stats(s: &Stats, precision: usize) -> String {
    format!("{:>9.p$} ± {:<8.p$} {:>9.p$}", s.mean, s.std, s.median, p = precision)
}

/// Prints the summary table (and per-case rows with `verbose`).
pub fn print_table(eval: &Evaluation, verbose: bool) {
    let s = &eval.summary;
    let privileged: Vec<&str> = eval.privileged_info.iter().map(|p| p.describe()).collect();
    println!(
        "{} on {} ({} cases, horizon {}, {:.1} s wall on {} threads; privileged: {})",
        eval.policy,
        eval.suite,
        eval.cases.len(),
        eval.horizon,
        eval.wall_s,
        rayon::current_num_threads(),
        if privileged.is_empty() { "none".to_owned() } else { privileged.join(", ") }
    );
    if verbose {
        println!(
            "{:<22} {:>9} {:>9} {:>9} {:>7} {:>7} {:>7} {:>9} {:>9}",
            "case",
            "dist mm",
            "sym mm",
            "align mm",
            "ni",
            "cover",
            "actions",
            "policy ms",
            "sim ms"
        );
        for c in &eval.cases {
            println!(
                "{:<22} {:>9.2} {:>9.2} {:>9.2} {:>7.3} {:>7.3} {:>7} {:>9.1} {:>9.1}",
                c.id,
                c.particle_distance_mm,
                c.particle_distance_sym_mm,
                c.particle_distance_aligned_mm,
                c.ni,
                c.coverage,
                c.actions,
                c.policy_ms,
                c.sim_ms
            );
        }
    }
    println!("{:<30} {:>9}   {:<8} {:>9}", "metric", "mean", "std", "median");
    let rows: [(&str, &Stats, usize); 9] = [
        ("particle_distance_mm", &s.particle_distance_mm, 2),
        ("particle_distance_sym_mm", &s.particle_distance_sym_mm, 2),
        ("particle_distance_aligned_mm", &s.particle_distance_aligned_mm, 2),
        ("particle_distance_aligned_sym_mm", &s.particle_distance_aligned_sym_mm, 2),
        ("ni", &s.ni, 3),
        ("coverage", &s.coverage, 3),
        ("actions", &s.actions, 2),
        ("policy_ms", &s.policy_ms, 1),
        ("sim_ms", &s.sim_ms, 1),
    ];
    for (name, stats, p) in rows {
        println!("{:<30} {}", name, fmt_stats(stats, p));
    }
    println!(
        "success on {:?}: {:.0} % at 5 mm, {:.0} % at 10 mm, {:.0} % at 20 mm",
        s.success.judged_on,
        100.0 * s.success.at_5mm,
        100.0 * s.success.at_10mm,
        100.0 * s.success.at_20mm
    );
}

/// Writes `eval` as pretty JSON, atomically.
pub fn write_json(path: &Path, eval: &Evaluation) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(eval)?;
    clothcorr_io::write_atomic(path, |f| std::io::Write::write_all(f, text.as_bytes()))
        .with_context(|| format!("writing {}", path.display()))
}

/// Renders the first `max_rows` cases' trajectories, one row each: every state of the episode
/// with the action taken from it marked, then the goal. Rows of shorter episodes are padded with
/// their last state so the grid stays rectangular.
pub fn write_trajectories(
    path: &Path,
    suite: &Suite,
    eval: &Evaluation,
    max_rows: usize,
) -> anyhow::Result<()> {
    let camera = PinholeCamera::fabricflownet();
    let longest = eval.episodes.iter().take(max_rows).map(|e| e.states.len()).max().unwrap_or(0);
    let mut rows = Vec::new();
    for (case, episode) in suite.cases.iter().zip(&eval.episodes).take(max_rows) {
        let mut row = Vec::with_capacity(longest + 1);
        for k in 0..longest {
            let state = &episode.states[k.min(episode.states.len().saturating_sub(1))];
            let mut img = clothcorr_vision::render_rgb(&camera, &suite.mesh, state)?;
            if let Some(action) = episode.actions.get(k) {
                let marks: Vec<PickPlaceMark> = action
                    .arms
                    .iter()
                    .map(|arm| PickPlaceMark { pick: arm.pick, place: arm.place })
                    .collect();
                clothcorr_vision::draw_pick_place(&mut img, &camera, &marks);
            }
            row.push(img);
        }
        row.push(clothcorr_vision::render_rgb(&camera, &suite.mesh, &case.goal)?);
        rows.push(row);
    }
    let img = clothcorr_vision::tile(&rows)?;
    save_png(path, &img).with_context(|| format!("writing {}", path.display()))
}

/// Renders the first `max_rows` cases as rows of start (with the actions) | goal | achieved.
pub fn write_picture(
    path: &Path,
    suite: &Suite,
    eval: &Evaluation,
    max_rows: usize,
) -> anyhow::Result<()> {
    let camera = PinholeCamera::fabricflownet();
    let marks: Vec<Vec<PickPlaceMark>> = eval
        .episodes
        .iter()
        .map(|e| {
            e.actions
                .iter()
                .flat_map(|a| {
                    a.arms.iter().map(|arm| PickPlaceMark { pick: arm.pick, place: arm.place })
                })
                .collect()
        })
        .collect();
    let rows: Vec<ReportRow<'_>> = suite
        .cases
        .iter()
        .zip(&eval.episodes)
        .zip(&marks)
        .take(max_rows)
        .map(|((c, e), m)| ReportRow {
            observation: &c.start,
            goal: &c.goal,
            achieved: &e.achieved,
            actions: m,
        })
        .collect();
    let mesh: &ClothMesh = &suite.mesh;
    let img = render_report(&camera, mesh, &rows)?;
    save_png(path, &img).with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        eval: EvalArgs,
    }

    fn check(extra: &[&str]) -> anyhow::Result<()> {
        let mut argv = vec!["eval", "--policy", "random", "--suite", "fold-aligned"];
        argv.extend_from_slice(extra);
        check_args(&Cli::try_parse_from(argv)?.eval)
    }

    #[test]
    fn meaningless_settings_are_refused_before_anything_runs() {
        assert!(check(&[]).is_ok());
        assert!(check(&["--cases", "3", "--horizon", "5", "--picture", "a.PNG"]).is_ok());
        let err = check(&["--cases", "0"]).unwrap_err().to_string();
        assert!(err.contains("--cases 1 or more"), "{err}");
        let err = check(&["--horizon", "0"]).unwrap_err().to_string();
        assert!(err.contains("1 to 1000"), "{err}");
        assert!(check(&["--horizon", "1001"]).is_err());
        let err = check(&["--picture", "x.txt"]).unwrap_err().to_string();
        assert!(err.contains(".png"), "{err}");
        assert!(check(&["--trajectory", "t"]).is_err());
    }
}
