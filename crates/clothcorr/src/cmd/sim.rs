//! `clothcorr sim …`: build scenes, run pick-and-place actions, benchmark the simulator.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::{Subcommand, ValueEnum};
use clothcorr_sim::{
    Arm, ClothSim, PickPlace, SimParams, TowelParams, load_state_npz, save_state_npz, scene,
};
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
        SimCommand::Bench { envs, runs } => bench_cmd(envs, runs),
    }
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
