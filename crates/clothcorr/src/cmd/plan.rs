//! `clothcorr plan --obs OBS --goal GOAL --policy P --json ACTION.json [--picture PLAN.png]`:
//! one action for a cloth a real camera saw, from a policy that needs no simulator state.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use clap::{Args, ValueEnum};
use clothcorr_geom::Aabb;
use clothcorr_sim::{Arm, PickPlace, SimParams, TowelParams};
use clothcorr_tasks::{CloudObservation, Decision};
use clothcorr_vision::{
    CloudFormat, DepthInput, Intrinsics, LoadedCloud, PickPlaceMark, PinholeCamera,
    TableFrameCloud, TableFrameOptions, TableFrameReport, TableMode, draw_pick_place, read_cloud,
    render_cloud, save_png, tile,
};
use nalgebra::{Isometry3, Matrix4, Point3, Vector3};
use serde::Serialize;

#[derive(Args)]
pub struct PlanArgs {
    /// The cloth now: a `.ply`, an `.npy` (N, 3) in metres, a clothcorr observation or state
    /// `.npz` (a state is observed through --camera), or a depth image (16-bit `.png` in mm, or
    /// `.npy` (H, W) in m) with --intrinsics.
    #[arg(long)]
    pub obs: PathBuf,
    /// The goal, in the same formats (a state `.npz` gives its complete cloud, every particle).
    #[arg(long)]
    pub goal: PathBuf,
    /// The policy: one that needs no simulator state (ffan-corrnet, hac-fold-estimated,
    /// hac-fold-goal-points, hac-smooth-none; docs/real-data.md).
    #[arg(long)]
    pub policy: String,
    /// Overrides of the policy's keys, `key=value` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Write the action and what was done to the inputs here as JSON (default: print it).
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Also draw the plan: the cloth with the action | the goal, seen from above (PNG).
    #[arg(long)]
    pub picture: Option<PathBuf>,
    /// Depth images: the camera's `fx,fy,cx,cy` in pixels.
    #[arg(long, value_parser = parse_intrinsics, allow_hyphen_values = true)]
    pub intrinsics: Option<Intrinsics>,
    /// Depth images: the camera's pose, a 4 × 4 `world_from_camera` in an `.npy`, or a `.json`
    /// holding the matrix (or a camera file with a `world_from_camera` key). With it the points
    /// are in the world frame and the table is taken as given (z = 0).
    #[arg(long)]
    pub world_from_camera: Option<PathBuf>,
    /// Where the table is: `auto` (given for clothcorr's files and posed depth images, else
    /// detected), `detect` (RANSAC: the largest plane) or `given` (z = 0, z up already).
    #[arg(long, value_enum, default_value = "auto")]
    pub table: TableArg,
    /// Keep only points inside this box of the table frame, `xmin,ymin,zmin,xmax,ymax,zmax` (m).
    #[arg(long, value_parser = parse_crop, allow_hyphen_values = true)]
    pub crop: Option<Aabb>,
    /// Detected tables: points at most this high above the table are the table (m).
    #[arg(long, default_value_t = 0.0015, value_parser = super::finite_f32)]
    pub min_height: f32,
    /// Detected tables: the RANSAC inlier distance of the table plane (m).
    #[arg(long, default_value_t = 0.001, value_parser = super::finite_f32)]
    pub table_threshold: f32,
    /// Keep the largest cluster of points connected within this radius (m): the cloth among
    /// clutter (default: 0.02 for detected tables, off for given ones).
    #[arg(long, value_parser = super::finite_f32)]
    pub cluster_radius: Option<f32>,
    /// Keep every cluster.
    #[arg(long, conflicts_with = "cluster_radius")]
    pub no_cluster: bool,
    /// The towel's side (m; default: the suites' towel).
    #[arg(long, value_parser = super::finite_f32)]
    pub towel_side: Option<f32>,
    /// The policy's episode seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The camera a state `.npz` given as --obs is observed through (`ffn`, `oblique`, or a
    /// camera JSON).
    #[arg(long, default_value = "ffn")]
    pub camera: String,
}

#[derive(ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum TableArg {
    /// `given` for clothcorr's own files and posed depth images, `detect` otherwise.
    Auto,
    /// Find the table (RANSAC), level it at z = 0 and keep the cloth above it.
    Detect,
    /// The cloud is in the table frame already.
    Given,
}

fn parse_floats<const N: usize>(s: &str, what: &str) -> Result<[f32; N], String> {
    let v: Vec<f32> = s
        .split(',')
        .map(|c| c.trim().parse::<f32>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("`{s}` is not {what} ({e})"))?;
    let arr: [f32; N] = v.try_into().map_err(|_| format!("`{s}`: pass {N} numbers, {what}"))?;
    if !arr.iter().all(|c| c.is_finite()) {
        return Err(format!("`{s}`: every number of {what} must be finite"));
    }
    Ok(arr)
}

fn parse_intrinsics(s: &str) -> Result<Intrinsics, String> {
    let [fx, fy, cx, cy] = parse_floats::<4>(s, "fx,fy,cx,cy in pixels")?;
    Intrinsics { fx, fy, cx, cy }.checked().map_err(|e| e.to_string())
}

fn parse_crop(s: &str) -> Result<Aabb, String> {
    let [x0, y0, z0, x1, y1, z1] = parse_floats::<6>(s, "xmin,ymin,zmin,xmax,ymax,zmax in m")?;
    if x0 > x1 || y0 > y1 || z0 > z1 {
        return Err(format!("`{s}`: each min must be at most its max"));
    }
    Ok(Aabb { min: Point3::new(x0, y0, z0), max: Point3::new(x1, y1, z1) })
}

/// A 4 × 4 `world_from_camera` from an `.npy` or a `.json` (a bare matrix, or an object with a
/// `world_from_camera` key such as `observe --camera-json` writes).
fn read_pose(path: &Path) -> anyhow::Result<Isometry3<f32>> {
    let m: Matrix4<f32> = match path.extension().and_then(|e| e.to_str()) {
        Some("npy") => {
            let a = clothcorr_vision::read_float_npy(path)
                .with_context(|| format!("--world-from-camera {}", path.display()))?;
            if a.shape() != [4, 4] {
                bail!(
                    "{}: world_from_camera has shape {:?}; pass a 4 × 4",
                    path.display(),
                    a.shape()
                );
            }
            Matrix4::from_fn(|r, c| a[[r, c]])
        }
        Some("json") => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            let v: serde_json::Value = serde_json::from_str(&text)
                .with_context(|| format!("{} is not JSON", path.display()))?;
            let m = v.get("world_from_camera").unwrap_or(&v);
            let rows: [[f32; 4]; 4] = serde_json::from_value(m.clone()).with_context(|| {
                format!("{}: expected a 4 × 4 array of numbers (world_from_camera)", path.display())
            })?;
            Matrix4::from_fn(|r, c| rows[r][c])
        }
        _ => bail!(
            "--world-from-camera {}: give a .npy or .json holding the 4 × 4 matrix",
            path.display()
        ),
    };
    // The camera's own checks: finite, a proper rotation, last row [0, 0, 0, 1].
    let camera = PinholeCamera::from_matrices(1, 1, nalgebra::Matrix3::identity(), m)
        .with_context(|| format!("--world-from-camera {}", path.display()))?;
    Ok(camera.world_from_camera())
}

/// What the policy decided, in the frame of `--obs`'s file.
#[derive(Serialize)]
struct PlanJson<'a> {
    policy: String,
    privileged_info: Vec<&'static str>,
    decision: &'static str,
    /// The arms, frame of the --obs file, metres.
    arms: Vec<Arm>,
    /// The same in the table frame (z up, table at z = 0).
    arms_table_frame: Vec<Arm>,
    towel_side_m: f32,
    policy_ms: f64,
    obs: InputJson<'a>,
    goal: InputJson<'a>,
}

#[derive(Serialize)]
struct InputJson<'a> {
    path: &'a Path,
    format: CloudFormat,
    #[serde(flatten)]
    frame: &'a TableFrameReport,
}

fn load_input(
    path: &Path,
    depth: Option<&DepthInput>,
    camera: &PinholeCamera,
    observed: bool,
    args: &PlanArgs,
) -> anyhow::Result<(LoadedCloud, TableFrameCloud)> {
    let what = if observed { "--obs" } else { "--goal" };
    let loaded = read_cloud(path, depth, camera, observed)
        .with_context(|| format!("reading {what} {}", path.display()))?;
    let mode = match args.table {
        TableArg::Given => TableMode::Given,
        TableArg::Detect => TableMode::Detect,
        TableArg::Auto if loaded.world_frame => TableMode::Given,
        TableArg::Auto => TableMode::Detect,
    };
    let mut options = TableFrameOptions::for_mode(mode);
    options.crop = args.crop;
    if mode == TableMode::Detect {
        options.min_height_m = args.min_height;
        options.ransac.inlier_threshold = args.table_threshold;
    }
    if args.no_cluster {
        options.cluster_radius_m = None;
    } else if let Some(r) = args.cluster_radius {
        options.cluster_radius_m = Some(r);
    }
    let frame = clothcorr_vision::to_table_frame(&loaded.points, &options)
        .with_context(|| format!("finding the cloth in {what} {}", path.display()))?;
    Ok((loaded, frame))
}

fn transform_arms(arms: &[Arm], t: &Isometry3<f32>) -> Vec<Arm> {
    arms.iter().map(|a| Arm { pick: t * a.pick, place: t * a.place }).collect()
}

pub fn run(args: PlanArgs) -> anyhow::Result<()> {
    if let Some(p) = &args.picture
        && !p.extension().is_some_and(|e| e.eq_ignore_ascii_case("png"))
    {
        bail!("--picture {}: the picture is a PNG; give a path ending in .png", p.display());
    }
    let resolved = super::policy::resolve_args(&args.policy, &args.set)?;
    let camera = super::vision::camera_named(&args.camera, 200)?;
    let world_from_camera = args.world_from_camera.as_deref().map(read_pose).transpose()?;
    let depth = args.intrinsics.map(|intrinsics| DepthInput { intrinsics, world_from_camera });
    if depth.is_none() && world_from_camera.is_some() {
        bail!("--world-from-camera is the pose of a depth image's camera; pass --intrinsics too");
    }
    let (obs_file, obs) = load_input(&args.obs, depth.as_ref(), &camera, true, &args)?;
    let (goal_file, goal) = load_input(&args.goal, depth.as_ref(), &camera, false, &args)?;
    if obs.report.table != goal.report.table {
        tracing::warn!(
            "the observation's table is {:?} and the goal's {:?}: their x and y agree only if \
             both frames share an origin; pass --table for both",
            obs.report.table,
            goal.report.table
        );
    }
    let towel_side = match args.towel_side {
        Some(s) if s > 0.0 => s,
        Some(s) => bail!("--towel-side {s}: pass the towel's side in metres (> 0)"),
        None => clothcorr_policies::ffan::towel_side(&TowelParams::default().mesh()?),
    };
    let params = SimParams::default();
    let mut policy = clothcorr_policies::make_policy(&resolved.config)
        .with_context(|| format!("making policy {}", resolved.config.label()))?;
    policy.reset(args.seed);
    let t = Instant::now();
    let decision = policy
        .act_on_clouds(&CloudObservation {
            observed: &obs.points,
            goal: &goal.points,
            params: &params,
            towel_side_m: towel_side,
        })
        .with_context(|| format!("planning with {}", resolved.config.label()))?;
    let policy_ms = t.elapsed().as_secs_f64() * 1e3;
    let (decision_word, table_arms) = match decision {
        Decision::Act(a) => ("act", a.arms),
        Decision::Done => ("done", Vec::new()),
    };
    let input_from_table = obs.table_from_input.inverse();
    let json = PlanJson {
        policy: resolved.config.label(),
        privileged_info: policy.privileges().iter().map(|p| p.describe()).collect(),
        decision: decision_word,
        arms: transform_arms(&table_arms, &input_from_table),
        arms_table_frame: table_arms.clone(),
        towel_side_m: towel_side,
        policy_ms,
        obs: InputJson { path: &args.obs, format: obs_file.format, frame: &obs.report },
        goal: InputJson { path: &args.goal, format: goal_file.format, frame: &goal.report },
    };
    let text = serde_json::to_string_pretty(&json)?;
    match &args.json {
        Some(path) => {
            clothcorr_io::write_atomic(path, |f| std::io::Write::write_all(f, text.as_bytes()))
                .with_context(|| format!("writing {}", path.display()))?;
            eprintln!("wrote {}", path.display());
        }
        None => println!("{text}"),
    }
    if let Some(path) = &args.picture {
        let action = PickPlace { arms: table_arms };
        write_picture(path, &obs.points, &goal.points, &action)?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}

/// The cloth with the action marked | the goal, both seen from straight above their middle,
/// high enough to hold both clouds.
fn write_picture(
    path: &Path,
    observed: &[Point3<f32>],
    goal: &[Point3<f32>],
    action: &PickPlace,
) -> anyhow::Result<()> {
    let all: Vec<Point3<f32>> = observed.iter().chain(goal).copied().collect();
    let bounds = clothcorr_geom::bounding_box(&all)?;
    let centre = bounds.centre();
    let extent = bounds.extents().x.max(bounds.extents().y).max(0.1);
    let fov = 45.0f32;
    let height = (0.6 * extent / (fov.to_radians() / 2.0).tan()).max(0.3) + bounds.max.z;
    let target = Point3::new(centre.x, centre.y, 0.0);
    let eye = target + Vector3::new(0.0, 0.0, height);
    let camera = PinholeCamera::look_at(400, 400, fov, eye, target, Vector3::y())?;
    let mut left = render_cloud(&camera, observed, clothcorr_vision::TOP_COLOUR);
    let marks: Vec<PickPlaceMark> =
        action.arms.iter().map(|a| PickPlaceMark { pick: a.pick, place: a.place }).collect();
    draw_pick_place(&mut left, &camera, &marks);
    let right = render_cloud(&camera, goal, clothcorr_vision::UNDERSIDE_COLOUR);
    let img = tile(&[vec![left, right]])?;
    save_png(path, &img).with_context(|| format!("writing {}", path.display()))
}
