//! `clothcorr gen --kind fold|smooth|corr --count N --seed S --out DIR [--shard I/K]`: training
//! data; `--kind corr --goals single-step|mixed|crumpled [--complete] --points N` makes CorrNet's
//! correspondence pairs.

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::{Args, ValueEnum};
use clothcorr_tasks::dataset::{DatasetKind, DatasetSpec, ShardSelection, generate_dataset_until};
use clothcorr_tasks::{CorrGoals, CorrSpec, FoldGenerator};
use indicatif::{ProgressBar, ProgressStyle};

#[derive(Clone, Copy, ValueEnum)]
pub enum Kind {
    Fold,
    Smooth,
    Corr,
}

/// The goal families of `--kind corr`.
#[derive(Clone, Copy, ValueEnum)]
pub enum Goals {
    /// A fold from a flat or folded start (the fold generator's).
    SingleStep,
    /// 50 % single-step, 50 % crumpled.
    Mixed,
    /// A crumpled start to another crumpled state of the towel.
    Crumpled,
}

/// The fold generators.
#[derive(Clone, Copy, ValueEnum)]
pub enum Generator {
    /// A boundary particle pulled towards the centre (the original data).
    Centre,
    /// Corner-biased picks placed anywhere, folds along arbitrary lines, two independent arms,
    /// folded starts.
    Wide,
}

#[derive(Args)]
pub struct GenArgs {
    /// What the samples are: folds of the flat towel, smoothing of crumpled ones, or CorrNet's
    /// correspondence pairs (visible cloud, complete goal, flow per point).
    #[arg(long, value_enum)]
    pub kind: Kind,
    /// The fold generator of the actions and folded starts.
    #[arg(long, value_enum, default_value = "centre")]
    pub generator: Generator,
    /// `--kind corr`: the goal family.
    #[arg(long, value_enum, required_if_eq("kind", "corr"))]
    pub goals: Option<Goals>,
    /// `--kind corr`: observe every particle instead of the camera's visible cloud.
    #[arg(long)]
    pub complete: bool,
    /// `--kind corr`: points per observation (thesis: 400, 2000).
    #[arg(long, required_if_eq("kind", "corr"))]
    pub points: Option<usize>,
    /// Number of samples.
    #[arg(long)]
    pub count: usize,
    /// Seed of the whole dataset (same seed, same bits).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output folder (manifest.json + shard_KKKKK.npz). Rerunning resumes.
    #[arg(long)]
    pub out: PathBuf,
    /// Make only shards k with k % K == I ("I/K"), e.g. to run K processes.
    #[arg(long)]
    pub shard: Option<String>,
    /// Samples per shard.
    #[arg(long, default_value_t = 256)]
    pub shard_size: usize,
    /// Share of samples whose goal is turned about z (U(0, 360)°) and moved (±0.05 m).
    #[arg(long, default_value_t = 0.0, value_parser = super::finite_f32)]
    pub rotate_fraction: f32,
}

fn parse_shard(s: &str) -> anyhow::Result<ShardSelection> {
    let Some((i, k)) = s.split_once('/') else { bail!("--shard {s}: expected I/K, e.g. 0/4") };
    let index: usize =
        i.trim().parse().with_context(|| format!("--shard {s}: I is not a number"))?;
    let of: usize = k.trim().parse().with_context(|| format!("--shard {s}: K is not a number"))?;
    Ok(ShardSelection { index, of })
}

pub fn run(args: GenArgs) -> anyhow::Result<()> {
    let kind = match args.kind {
        Kind::Fold => DatasetKind::Fold,
        Kind::Smooth => DatasetKind::Smooth,
        Kind::Corr => DatasetKind::Corr,
    };
    let mut spec = DatasetSpec::new(kind, args.count, args.seed);
    spec.shard_size = args.shard_size;
    spec.rotate_fraction = args.rotate_fraction;
    spec.generator = match args.generator {
        Generator::Centre => FoldGenerator::Centre,
        Generator::Wide => FoldGenerator::Wide,
    };
    let goals = args.goals.map(|g| match g {
        Goals::SingleStep => CorrGoals::SingleStep,
        Goals::Mixed => CorrGoals::Mixed,
        Goals::Crumpled => CorrGoals::Crumpled,
    });
    spec.corr = match (goals, args.points) {
        (Some(goals), Some(points)) => Some(CorrSpec { goals, complete: args.complete, points }),
        (None, None) if !args.complete => None,
        _ => bail!(
            "--goals, --points and --complete go with --kind corr, and corr needs both --goals and --points"
        ),
    };
    let selection = match &args.shard {
        Some(s) => parse_shard(s)?,
        None => ShardSelection::default(),
    };
    let mine: usize = (0..spec.shards())
        .filter(|k| k % selection.of.max(1) == selection.index)
        .map(|k| spec.shard_range(k).len())
        .sum();
    let bar = ProgressBar::new(mine as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} samples, {per_sec}, eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let cancel = super::interrupt::on_sigint();
    let report = generate_dataset_until(&args.out, &spec, selection, None, &|| bar.inc(1), &cancel)
        .with_context(|| format!("generating into {}", args.out.display()))?;
    bar.finish_and_clear();
    let repaired = match (report.shards_regenerated, report.temps_removed) {
        (0, 0) => String::new(),
        (s, t) => format!(
            " ({s} of them found corrupt and regenerated, {t} stale temporary files removed)"
        ),
    };
    println!(
        "{}: {} shards written{repaired}, {} already complete (skipped); {} samples in {:.1} s = {:.2} samples/s on {} threads",
        args.out.display(),
        report.shards_written,
        report.shards_skipped,
        report.samples_made,
        report.seconds,
        report.samples_made as f64 / report.seconds.max(1e-9),
        rayon::current_num_threads()
    );
    Ok(())
}
