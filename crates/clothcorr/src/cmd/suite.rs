//! `clothcorr suite list|show NAME|render NAME --out DIR|nearest --suite NAME --data DIR`: the
//! named benchmark suites.

use std::path::PathBuf;

use anyhow::Context;
use clap::Subcommand;
use clothcorr_tasks::{
    CacheStatus, EpisodeMetrics, FoldData, NearestReport, SUITES, Suite, load_or_generate,
    nearest_training_goals, particle_distance_mm,
};
use clothcorr_vision::{PinholeCamera, render_rgb, save_png, tile};
use serde::Serialize;

#[derive(Subcommand)]
pub enum SuiteCommand {
    /// List the suites: cases, default horizon, the distance each is judged on, cache state.
    List {
        /// Folder the suites are cached in.
        #[arg(long, default_value = "data/suites")]
        data: PathBuf,
    },
    /// Show one suite's cases (generating and caching it first if needed).
    Show {
        /// The suite.
        name: String,
        /// Folder the suites are cached in.
        #[arg(long, default_value = "data/suites")]
        data: PathBuf,
    },
    /// Render every case of a suite (start | goal) into DIR, and one grid of all goals.
    Render {
        /// The suite.
        name: String,
        /// Folder to write the pictures to.
        #[arg(long)]
        out: PathBuf,
        /// Folder the suites are cached in.
        #[arg(long, default_value = "data/suites")]
        data: PathBuf,
    },
    /// Write a suite's cases as a goals folder (`ID_start.npz`, `ID_goal.npz`, `goals.toml`):
    /// `clothcorr eval --goals DIR` then gives the suite's results, and the folder is a
    /// template for one's own cases.
    Export {
        /// The suite.
        name: String,
        /// The folder to write (new, or without a goals.toml).
        #[arg(long)]
        out: PathBuf,
        /// Folder the suites are cached in.
        #[arg(long, default_value = "data/suites")]
        data: PathBuf,
    },
    /// For each case, the distance from its goal to the nearest goal of a training set (the
    /// suite's judged distance), with the median, min and max: what a method that retrieves
    /// training examples reports beside its results.
    Nearest {
        /// The suite.
        #[arg(long)]
        suite: String,
        /// The training set: a folder made by `clothcorr gen` (manifest.json + shards).
        #[arg(long)]
        data: PathBuf,
        /// Write the per-case distances and the summary as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Folder the suites are cached in.
        #[arg(long, default_value = "data/suites")]
        suites: PathBuf,
    },
}

/// What `suite nearest --json` writes: the report, the training folder and the time taken.
#[derive(Serialize)]
struct NearestJson<'a> {
    data: String,
    wall_s: f64,
    #[serde(flatten)]
    report: &'a NearestReport,
}

/// Loads (or generates and caches) a suite, telling the user which.
pub fn load(data: &std::path::Path, name: &str) -> anyhow::Result<Suite> {
    let t = std::time::Instant::now();
    let (suite, status) = load_or_generate(data, name)
        .with_context(|| format!("loading suite {name} from {}", data.display()))?;
    if let CacheStatus::Generated(why) = &status {
        eprintln!(
            "generated suite {name} ({why}): {} cases in {:.1} s, cached in {}",
            suite.cases.len(),
            t.elapsed().as_secs_f64(),
            data.join(name).display()
        );
    }
    Ok(suite)
}

pub fn run(command: SuiteCommand) -> anyhow::Result<()> {
    match command {
        SuiteCommand::List { data } => {
            println!(
                "{:<16} {:>5} {:>7} {:<18} {:<7} description",
                "suite", "cases", "horizon", "judged on", "cached"
            );
            for s in &SUITES {
                let cached = data.join(s.name).join("index.json").exists();
                println!(
                    "{:<16} {:>5} {:>7} {:<18} {:<7} {}",
                    s.name,
                    s.count,
                    s.horizon,
                    format!("{:?}", s.judged_on),
                    if cached { "yes" } else { "no" },
                    s.description
                );
            }
            Ok(())
        }
        SuiteCommand::Export { name, out, data } => {
            let suite = load(&data, &name)?;
            clothcorr_tasks::export_goals_dir(&suite, &out)
                .with_context(|| format!("exporting suite {name} to {}", out.display()))?;
            println!(
                "wrote {} cases of {name} to {}; evaluate them with `clothcorr eval --goals {} \
                 --policy P`",
                suite.cases.len(),
                out.display(),
                out.display()
            );
            Ok(())
        }
        SuiteCommand::Show { name, data } => {
            let suite = load(&data, &name)?;
            println!("{}: {}", suite.spec.name, suite.spec.description);
            println!(
                "towel {} x {} at {} m, {} cases, horizon {}, judged on {:?}",
                suite.towel.rows,
                suite.towel.cols,
                suite.towel.spacing,
                suite.cases.len(),
                suite.spec.horizon,
                suite.spec.judged_on
            );
            println!(
                "{:<30} {:>7} {:>8} {:>16} {:>14} {:>13}",
                "case", "actions", "arms", "goal rot (deg)", "start→goal mm", "start cover"
            );
            for c in &suite.cases {
                let arms: Vec<String> =
                    c.goal_actions.iter().map(|a| a.arms.len().to_string()).collect();
                let d = particle_distance_mm(&suite.mesh, &c.start, &c.goal)?;
                let m = EpisodeMetrics::measure(&suite.mesh, &c.start, &c.start, &c.goal)?;
                println!(
                    "{:<30} {:>7} {:>8} {:>16.1} {:>14.1} {:>13.3}",
                    c.id,
                    c.goal_actions.len(),
                    if arms.is_empty() { "-".to_owned() } else { arms.join(",") },
                    c.goal_rotation_deg,
                    d,
                    m.coverage
                );
            }
            Ok(())
        }
        SuiteCommand::Render { name, out, data } => {
            let suite = load(&data, &name)?;
            let camera = PinholeCamera::fabricflownet();
            let mut goals = Vec::new();
            for c in &suite.cases {
                let start = render_rgb(&camera, &suite.mesh, &c.start)?;
                let goal = render_rgb(&camera, &suite.mesh, &c.goal)?;
                let path = out.join(format!("{}_{}.png", suite.spec.name, c.id));
                save_png(&path, &tile(&[vec![start.clone(), goal.clone()]])?)
                    .with_context(|| format!("writing {}", path.display()))?;
                goals.push(if suite.spec.name.starts_with("smooth") { start } else { goal });
            }
            let grid: Vec<Vec<_>> = goals.chunks(10).map(|r| r.to_vec()).collect();
            let path = out.join(format!("{}.png", suite.spec.name));
            save_png(&path, &tile(&grid)?)
                .with_context(|| format!("writing {}", path.display()))?;
            println!(
                "wrote {} case pictures (start | goal) and {}",
                suite.cases.len(),
                path.display()
            );
            Ok(())
        }
        SuiteCommand::Nearest { suite, data, json, suites } => {
            let t = std::time::Instant::now();
            let suite = load(&suites, &suite)?;
            let training = FoldData::load(&data, None)
                .with_context(|| format!("reading the training set {}", data.display()))?;
            let report = nearest_training_goals(&suite, &training)?;
            let wall_s = t.elapsed().as_secs_f64();
            println!(
                "{}: nearest of {} training goals in {} ({:?} distance; {:.1} s on {} threads)",
                report.suite,
                report.samples,
                data.display(),
                report.judged_on,
                wall_s,
                rayon::current_num_threads()
            );
            println!("{:<32} {:>11} {:>15}", "case", "nearest mm", "training sample");
            for c in &report.cases {
                println!("{:<32} {:>11.2} {:>15}", c.id, c.nearest_mm, c.nearest_sample);
            }
            println!(
                "median {:.2} mm, min {:.2}, max {:.2}",
                report.median_nearest_mm, report.min_nearest_mm, report.max_nearest_mm
            );
            if let Some(path) = json {
                let out = NearestJson { data: data.display().to_string(), wall_s, report: &report };
                let text = serde_json::to_string_pretty(&out)?;
                clothcorr_io::write_atomic(&path, |f| {
                    std::io::Write::write_all(f, text.as_bytes())
                })
                .with_context(|| format!("writing {}", path.display()))?;
                println!("wrote {}", path.display());
            }
            Ok(())
        }
    }
}
