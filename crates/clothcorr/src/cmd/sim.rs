//! `clothcorr sim …`: build scenes, run pick-and-place actions, benchmark the simulator.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::{Subcommand, ValueEnum};
use clothcorr_sim::soak::{
    Measures, SoakConfig, SoakReport, ViolationKind, Worst, WorstValues, combined_hash, soak,
};
use clothcorr_sim::{
    Arm, ClothSim, PickPlace, SimParams, TowelParams, load_state_npz, save_state_npz, scene,
};
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::Point3;
use rayon::prelude::*;
use serde_json::json;

#[derive(Subcommand)]
pub enum SimCommand {
    /// Build a starting state and write it to an .npz state file.
    Scene {
        /// What to build.
        kind: SceneKind,
        /// Particle rows of the towel.
        #[arg(long, default_value_t = 48)]
        rows: usize,
        /// Particle columns of the towel.
        #[arg(long, default_value_t = 48)]
        cols: usize,
        /// Seed of the crumple and of the fold before a flip.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Rotate the result about the vertical axis through its centre, degrees.
        #[arg(long, default_value_t = 0.0, allow_negative_numbers = true, value_parser = super::finite_f32)]
        rotate: f32,
        /// State file to write (.npz).
        #[arg(long)]
        out: PathBuf,
    },
    /// Run one pick-and-place (a second --pick/--place pair is the second arm); prints one line
    /// of JSON.
    PickPlace {
        /// Start state (.npz); without it the flat default towel.
        #[arg(long)]
        from: Option<PathBuf>,
        /// Pick point X,Y,Z in metres (give it twice for two arms).
        #[arg(long, required = true, allow_hyphen_values = true, value_parser = parse_point)]
        pick: Vec<Point3<f32>>,
        /// Place point X,Y,Z in metres, one per --pick.
        #[arg(long, required = true, allow_hyphen_values = true, value_parser = parse_point)]
        place: Vec<Point3<f32>>,
        /// State file to write (.npz).
        #[arg(long)]
        out: PathBuf,
    },
    /// Soak the simulator: seeded random one- and two-arm pick-and-places (the extremes
    /// included) on one towel after another, every step and every action's end checked
    /// (NaN/Inf, below the table, speed, edge stretch, interpenetration). Exits non-zero on any
    /// violation, after writing the report.
    Soak(SoakArgs),
    /// Benchmark the 48 x 48 corner-to-opposite-corner fold.
    Bench {
        /// Also measure this many environments stepped in parallel with rayon.
        #[arg(long)]
        envs: Option<usize>,
        /// Runs per configuration (at least 20).
        #[arg(long, default_value_t = 20)]
        runs: usize,
    },
}

#[derive(clap::Args)]
pub struct SoakArgs {
    /// Pick-and-places in all, split evenly among the towels (the first towels take the
    /// remainder); each towel runs its share on itself, one action after another.
    #[arg(long, default_value_t = 10000)]
    actions: usize,
    /// Seed of the action generator (each towel's generator starts from it).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Particle rows of the one towel to soak (with --cols); without, 48 x 48, 40 x 40 and
    /// 48 x 32 towels, in parallel (rayon), each on one thread.
    #[arg(long, requires = "cols")]
    rows: Option<usize>,
    /// Particle columns of the one towel to soak (with --rows).
    #[arg(long, requires = "rows")]
    cols: Option<usize>,
    /// Projections of the stretch constraints per substep (`SimParams::stretch_iterations`;
    /// default the simulator's).
    #[arg(long)]
    stretch_iterations: Option<usize>,
    /// Write the report (JSON) here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write a PNG of the worst values per action here: panels max speed, max edge stretch,
    /// closest non-neighbour pair, lowest particle; blue during the action, red after it.
    #[arg(long)]
    plot: Option<PathBuf>,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum SceneKind {
    /// The flat towel centred at the origin.
    Flat,
    /// VCD's crumple: lift one seeded random particle, drop it.
    Crumple,
    /// A seeded corner folded in, then the towel turned over (folds underneath).
    Flip,
}

fn parse_point(s: &str) -> Result<Point3<f32>, String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        return Err(format!("expected X,Y,Z in metres (three numbers), got {s:?}"));
    }
    let mut v = [0.0f32; 3];
    for (k, p) in parts.iter().enumerate() {
        v[k] = p.parse().map_err(|e| format!("{p:?} in {s:?} is not a number: {e}"))?;
        if !v[k].is_finite() {
            return Err(format!("{p:?} in {s:?} is not finite"));
        }
    }
    Ok(Point3::new(v[0], v[1], v[2]))
}

pub fn run(command: SimCommand) -> anyhow::Result<()> {
    match command {
        SimCommand::Scene { kind, rows, cols, seed, rotate, out } => {
            scene_cmd(kind, rows, cols, seed, rotate, &out)
        }
        SimCommand::PickPlace { from, pick, place, out } => {
            pick_place_cmd(from.as_deref(), &pick, &place, &out)
        }
        SimCommand::Soak(args) => soak_cmd(&args),
        SimCommand::Bench { envs, runs } => bench_cmd(envs, runs),
    }
}

fn soak_cmd(args: &SoakArgs) -> anyhow::Result<()> {
    let sizes = match (args.rows, args.cols) {
        (Some(r), Some(c)) => vec![(r, c)],
        _ => vec![(48, 48), (40, 40), (48, 32)],
    };
    if args.actions < sizes.len() {
        bail!("--actions {}: give at least one action per towel ({})", args.actions, sizes.len());
    }
    let configs: Vec<SoakConfig> = sizes
        .iter()
        .enumerate()
        .map(|(k, &(rows, cols))| {
            let share = args.actions / sizes.len() + usize::from(k < args.actions % sizes.len());
            SoakConfig {
                towel: TowelParams { rows, cols, ..TowelParams::default() },
                params: SimParams {
                    stretch_iterations: args
                        .stretch_iterations
                        .unwrap_or(SimParams::default().stretch_iterations),
                    ..SimParams::default()
                },
                actions: share,
                seed: args.seed,
            }
        })
        .collect();
    for c in &configs {
        c.towel.mesh().with_context(|| format!("towel {} x {}", c.towel.rows, c.towel.cols))?;
    }
    let isa = clothcorr_io::isa::isa();
    tracing::info!(actions = args.actions, seed = args.seed, ?sizes, ?isa, "soak starting");
    let bar = ProgressBar::new(args.actions as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} actions, {per_sec}, eta {eta} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let t = Instant::now();
    let reports: Vec<SoakReport> = configs
        .par_iter()
        .map(|config| {
            let (rows, cols) = (config.towel.rows, config.towel.cols);
            let report = soak(config, |record| {
                bar.inc(1);
                for v in &record.violations {
                    tracing::debug!(
                        rows, cols, action = v.action, kind = ?v.kind, value = v.value,
                        bound = v.bound, arms = ?record.action.arms, "violation"
                    );
                }
            });
            if let Ok(r) = &report {
                tracing::info!(
                    rows, cols, actions = r.actions, violations = r.violation_count(),
                    hash = %r.final_state_hash, seconds = r.seconds, "towel soaked"
                );
            }
            report
        })
        .collect::<Result<_, _>>()
        .context("soaking")?;
    bar.finish_and_clear();
    let seconds = t.elapsed().as_secs_f64();
    let sum = |pick: fn(&SoakReport) -> &std::collections::BTreeMap<ViolationKind, usize>| {
        let mut total: std::collections::BTreeMap<ViolationKind, usize> =
            ViolationKind::ALL.iter().map(|&k| (k, 0)).collect();
        for r in &reports {
            for (k, n) in pick(r) {
                *total.entry(*k).or_default() += n;
            }
        }
        total
    };
    let (violations, at_rest) = (sum(|r| &r.violations), sum(|r| &r.violations_at_rest));
    let total: usize = violations.values().sum();
    let hash = combined_hash(&reports);
    let summary = json!({
        "actions": args.actions,
        "seed": args.seed,
        "towels": sizes.iter().map(|&(r, c)| format!("{r}x{c}")).collect::<Vec<_>>(),
        "split": "actions split evenly among the towels, each towel soaked on one thread",
        "threads": rayon::current_num_threads(),
        "isa": format!("{isa:?}"),
        "violations": violations,
        "violations_at_rest": at_rest,
        "worst": worst_over(&reports, |r| &r.worst),
        "worst_at_rest": worst_over(&reports, |r| &r.worst_at_rest),
        "quantiles": quantiles(&reports),
        "final_state_hash": hash,
        "seconds": seconds,
        "actions_per_s": args.actions as f64 / seconds.max(1e-9),
        "per_towel": reports,
    });
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&summary)?;
        clothcorr_io::write_atomic(path, |f| std::io::Write::write_all(f, text.as_bytes()))
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if let Some(path) = &args.plot {
        clothcorr_rl::curves::write_panels_png(path, &worst_panels(&reports))
            .with_context(|| format!("writing {}", path.display()))?;
    }
    println!(
        "{}",
        json!({
            "actions": args.actions,
            "seed": args.seed,
            "violations": summary["violations"],
            "violations_at_rest": summary["violations_at_rest"],
            "worst": summary["worst"],
            "quantiles": summary["quantiles"],
            "final_state_hash": hash,
            "seconds": seconds,
            "actions_per_s": summary["actions_per_s"],
        })
    );
    if total > 0 {
        bail!(
            "the soak found {total} violations ({}); see the report",
            violations
                .iter()
                .filter(|(_, n)| **n > 0)
                .map(|(k, n)| format!("{n} {k:?}"))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    Ok(())
}

/// Median, 99th percentile and maximum (minimum for the lower-is-worse quantities) over all
/// actions of each quantity, during the actions and in the states they left.
fn quantiles(reports: &[SoakReport]) -> serde_json::Value {
    let of = |phase: usize, get: fn(&Measures) -> Option<f32>, lower_is_worse: bool| {
        let mut v: Vec<f32> = reports
            .iter()
            .flat_map(|r| &r.series)
            .filter_map(|(d, a)| get(if phase == 0 { d } else { a }))
            .collect();
        v.sort_by(|a, b| if lower_is_worse { b.total_cmp(a) } else { a.total_cmp(b) });
        let at = |q: f64| v.get(((v.len() as f64 - 1.0) * q).round() as usize).copied();
        json!({"median": at(0.5), "p99": at(0.99), "worst": v.last()})
    };
    let phase = |p: usize| {
        json!({
            "max_speed_m_per_s": of(p, |m| Some(m.max_speed), false),
            "max_stretch": of(p, |m| Some(m.max_stretch), false),
            "min_z_m": of(p, |m| Some(m.min_z), true),
            "min_pair_distance_m": of(p, |m| m.min_pair_distance, true),
        })
    };
    json!({"during": phase(0), "at_rest": phase(1)})
}

/// The worst value of each quantity over the towels, with the towel and action.
fn worst_over(reports: &[SoakReport], pick: fn(&SoakReport) -> &WorstValues) -> serde_json::Value {
    let at = |r: &SoakReport, w: &Worst| json!({"value": w.value, "towel": format!("{}x{}", r.rows, r.cols), "action": w.action});
    let best = |better: fn(f32, f32) -> bool, get: fn(&WorstValues) -> Option<Worst>| {
        let mut out: Option<(&SoakReport, Worst)> = None;
        for r in reports {
            if let Some(w) = get(pick(r))
                && out.is_none_or(|(_, o)| better(w.value, o.value))
            {
                out = Some((r, w));
            }
        }
        out.map(|(r, w)| at(r, &w))
    };
    let lower = |a: f32, b: f32| a < b || a.is_nan();
    let higher = |a: f32, b: f32| a > b || a.is_nan();
    json!({
        "min_z_m": best(lower, |w| Some(w.min_z)),
        "max_speed_m_per_s": best(higher, |w| Some(w.max_speed)),
        "max_stretch": best(higher, |w| Some(w.max_stretch)),
        "min_pair_distance_m": best(lower, |w| w.min_pair_distance),
        "non_finite": best(higher, |w| Some(w.non_finite)),
    })
}

/// Panels of the worst values over time, the towels one after another, each point the worst of
/// a window of actions (about 200 windows in all): max speed (m/s), max edge stretch, closest
/// non-neighbour pair (m; the search radius, `collision_distance`, where none was closer) and
/// lowest particle (m); during the actions (blue) and after them (red).
fn worst_panels(reports: &[SoakReport]) -> Vec<Vec<Vec<(f64, f64)>>> {
    let radius = SimParams::default().collision_distance;
    /// A quantity of a measure (the search radius given) and whether higher is worse.
    type Quantity = (fn(&Measures, f32) -> f32, bool);
    let quantities: [Quantity; 4] = [
        (|m, _| m.max_speed, true),
        (|m, _| m.max_stretch, true),
        (|m, r| m.min_pair_distance.unwrap_or(r), false),
        (|m, _| m.min_z, false),
    ];
    let all: Vec<&(Measures, Measures)> = reports.iter().flat_map(|r| &r.series).collect();
    let window = all.len().div_ceil(200).max(1);
    quantities
        .iter()
        .enumerate()
        .map(|(q, &(get, higher))| {
            let worst = |a: f32, b: f32| if higher { a.max(b) } else { a.min(b) };
            let mut during = Vec::new();
            let mut after = Vec::new();
            for (w, chunk) in all.chunks(window).enumerate() {
                let x = (w * window + chunk.len()) as f64;
                let d = chunk.iter().map(|m| get(&m.0, radius)).reduce(worst);
                let a = chunk.iter().map(|m| get(&m.1, radius)).reduce(worst);
                // The pair distance is measured after the actions only.
                if let Some(d) = d.filter(|_| q != 2) {
                    during.push((x, d as f64));
                }
                if let Some(a) = a {
                    after.push((x, a as f64));
                }
            }
            vec![during, after]
        })
        .collect()
}

fn scene_cmd(
    kind: SceneKind,
    rows: usize,
    cols: usize,
    seed: u64,
    rotate: f32,
    out: &std::path::Path,
) -> anyhow::Result<()> {
    let towel = TowelParams { rows, cols, ..TowelParams::default() };
    let params = SimParams::default();
    let mesh = towel.mesh().context("building the towel")?;
    let t = Instant::now();
    let state = match kind {
        SceneKind::Flat => scene::flat(&mesh, &params),
        SceneKind::Crumple => scene::crumple(&towel, &params, seed).context("crumpling")?,
        SceneKind::Flip => {
            let mut sim = ClothSim::flat(&towel, params.clone())?;
            let action = scene::random_corner_fold(&mesh, &sim.state(), seed);
            sim.pick_place(&action).context("folding before the flip")?;
            scene::flip(&sim.state())
        }
    };
    let state =
        if rotate != 0.0 { scene::rotate_about_z(&state, rotate.to_radians()) } else { state };
    save_state_npz(out, &mesh, &state).with_context(|| format!("writing {}", out.display()))?;
    println!(
        "{}",
        json!({
            "out": out.display().to_string(),
            "rows": rows,
            "cols": cols,
            "particles": mesh.len(),
            "seed": seed,
            "wall_ms": t.elapsed().as_secs_f64() * 1e3,
        })
    );
    Ok(())
}

fn pick_place_cmd(
    from: Option<&std::path::Path>,
    pick: &[Point3<f32>],
    place: &[Point3<f32>],
    out: &std::path::Path,
) -> anyhow::Result<()> {
    if pick.len() != place.len() {
        bail!("got {} --pick but {} --place; give one --place per --pick", pick.len(), place.len());
    }
    let params = SimParams::default();
    let towel = TowelParams::default();
    let mut sim = match from {
        Some(path) => {
            let (mesh, state) =
                load_state_npz(path).with_context(|| format!("reading {}", path.display()))?;
            ClothSim::new(mesh, towel.mass, params, &state)?
        }
        None => ClothSim::flat(&towel, params)?,
    };
    let action = PickPlace {
        arms: pick.iter().zip(place).map(|(&pick, &place)| Arm { pick, place }).collect(),
    };
    let t = Instant::now();
    let report = sim.pick_place(&action).context("running the pick-and-place")?;
    let wall_ms = t.elapsed().as_secs_f64() * 1e3;
    save_state_npz(out, sim.mesh(), &sim.state())
        .with_context(|| format!("writing {}", out.display()))?;
    println!(
        "{}",
        json!({
            "out": out.display().to_string(),
            "steps_simulated": report.steps_simulated,
            "steps_skipped": report.steps_skipped,
            "settle_steps": report.settle_steps,
            "grasped": report.grasped,
            "wall_ms": wall_ms,
            "final_max_speed": report.final_max_speed,
            "settled": report.settled,
        })
    );
    Ok(())
}

/// CPU time of the calling thread, seconds (Linux `/proc/thread-self/schedstat`); `None`
/// elsewhere. Wall time on a shared machine counts other processes' work too.
fn thread_cpu_seconds() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: f64 = s.split_whitespace().next()?.parse().ok()?;
    Some(ns * 1e-9)
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) }
}

fn corner_fold() -> PickPlace {
    PickPlace::one_arm(Point3::new(-0.147, -0.147, 0.0), Point3::new(0.147, 0.147, 0.0))
}

fn bench_cmd(envs: Option<usize>, runs: usize) -> anyhow::Result<()> {
    if runs < 20 {
        bail!("--runs {runs}: the benchmark takes the median of at least 20 runs");
    }
    let towel = TowelParams::default();
    let mut results = Vec::new();
    for self_collision in [true, false] {
        let params = SimParams { self_collision, ..SimParams::default() };
        let start = ClothSim::flat(&towel, params.clone())?;
        let (mut wall, mut cpu) = (Vec::new(), Vec::new());
        let mut substeps = 0u64;
        let mut steps = 0usize;
        for _ in 0..runs {
            let mut sim = start.clone();
            let (t, c) = (Instant::now(), thread_cpu_seconds());
            let report = sim.pick_place(&corner_fold())?;
            wall.push(t.elapsed().as_secs_f64() * 1e3);
            if let (Some(c0), Some(c1)) = (c, thread_cpu_seconds()) {
                cpu.push((c1 - c0) * 1e3);
            }
            substeps = sim.counters().substeps;
            steps = report.steps_simulated;
        }
        let wall_ms = median(&mut wall);
        let cpu_ms = if cpu.is_empty() { None } else { Some(median(&mut cpu)) };
        let particle_substeps = (substeps as usize * towel.rows * towel.cols) as f64;
        results.push(json!({
            "what": "48x48 corner-to-opposite-corner pick-and-place, one thread",
            "self_collision": self_collision,
            "runs": runs,
            "median_wall_ms": wall_ms,
            "median_cpu_ms": cpu_ms,
            "steps_simulated": steps,
            "substeps": substeps,
            "particle_substeps_per_s_wall": particle_substeps / (wall_ms * 1e-3),
            "particle_substeps_per_s_cpu": cpu_ms.map(|c| particle_substeps / (c * 1e-3)),
        }));
    }
    if let Some(envs) = envs {
        if envs == 0 {
            bail!("--envs 0: give at least one environment");
        }
        let start = ClothSim::flat(&towel, SimParams::default())?;
        let rounds = runs.div_ceil(envs).max(1);
        let t = Instant::now();
        for _ in 0..rounds {
            let reports: Vec<_> = (0..envs)
                .into_par_iter()
                .map(|_| {
                    let mut sim = start.clone();
                    sim.pick_place(&corner_fold())
                })
                .collect();
            for r in reports {
                r?;
            }
        }
        let secs = t.elapsed().as_secs_f64();
        results.push(json!({
            "what": "corner folds of parallel environments (rayon)",
            "envs": envs,
            "threads": rayon::current_num_threads(),
            "actions": rounds * envs,
            "actions_per_s": (rounds * envs) as f64 / secs,
        }));
    }
    for r in results {
        println!("{r}");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn soak_writes_its_report_and_plot_and_repeats_its_hash() {
        let dir = tempfile::tempdir().unwrap();
        let args = |name: &str| SoakArgs {
            actions: 4,
            seed: 3,
            rows: Some(10),
            cols: Some(10),
            stretch_iterations: None,
            json: Some(dir.path().join(format!("{name}.json"))),
            plot: Some(dir.path().join(format!("{name}.png"))),
        };
        // The simulator breaks the speed and stretch bounds (docs/reliability.md): the command
        // then fails, after writing the report.
        let outcome = soak_cmd(&args("a"));
        let _ = soak_cmd(&args("b"));
        let read = |name: &str| -> serde_json::Value {
            let text = std::fs::read_to_string(dir.path().join(format!("{name}.json"))).unwrap();
            serde_json::from_str(&text).unwrap()
        };
        let (a, b) = (read("a"), read("b"));
        let total: u64 =
            a["violations"].as_object().unwrap().values().map(|v| v.as_u64().unwrap()).sum();
        assert_eq!(outcome.is_err(), total > 0, "exit status follows the violations");
        assert_eq!(a["final_state_hash"], b["final_state_hash"]);
        assert_eq!(a["final_state_hash"].as_str().unwrap().len(), 16);
        assert_eq!(a["towels"], json!(["10x10"]));
        assert_eq!(a["per_towel"][0]["actions"], 4);
        assert!(dir.path().join("a.png").exists());
        // Too few actions for the towels is refused before anything runs.
        let few = SoakArgs { actions: 2, rows: None, cols: None, ..args("c") };
        assert!(soak_cmd(&few).is_err());
        assert!(!dir.path().join("c.json").exists());
    }
}
