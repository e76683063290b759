//! `clothcorr observe …`, `clothcorr render …`, `clothcorr coverage …`: what the camera sees of
//! a state file, pictures of state files, and the SoftGym covered area.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use clap::{Args, ValueEnum};
use clothcorr_sim::{ClothMesh, ClothState, load_state_npz_with_spacing};
use clothcorr_vision::{
    CameraPreset, CloudSource, ObserveOptions, PickPlaceMark, PinholeCamera, VisibilityRule,
    covered_area, draw_pick_place, normalized_coverage, normalized_improvement, observe,
    render_rgb, save_gif, save_observation_npz, save_png, tile,
};
use nalgebra::Point3;

/// Camera options shared by `observe` and `render`.
#[derive(Args, Debug, Clone)]
pub struct CameraArgs {
    /// `ffn` (FabricFlowNet's: straight down from 0.65 m, 45° field of view), `oblique`, or the
    /// path of a JSON file {"width", "height", "intrinsics": 3x3, "world_from_camera": 4x4}.
    #[arg(long, default_value = "ffn")]
    camera: String,
    /// Image width and height in pixels for a named camera (a JSON camera keeps its own size).
    #[arg(long, default_value_t = 200)]
    resolution: usize,
}

impl CameraArgs {
    fn camera(&self) -> anyhow::Result<PinholeCamera> {
        camera_named(&self.camera, self.resolution)
    }
}

/// The camera `name` names: a preset (`ffn`, `oblique`) at `resolution` × `resolution`, or a
/// camera JSON file.
pub fn camera_named(name: &str, resolution: usize) -> anyhow::Result<PinholeCamera> {
    if let Some(preset) = CameraPreset::from_name(name) {
        return preset
            .camera(resolution, resolution)
            .with_context(|| format!("building the `{name}` camera"));
    }
    let path = Path::new(name);
    if !path.exists() {
        bail!("unknown camera `{name}`: use `ffn`, `oblique` or the path of a camera JSON file");
    }
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading camera file {}", path.display()))?;
    PinholeCamera::from_json(&text)
        .with_context(|| format!("parsing camera file {}", path.display()))
}

#[derive(ValueEnum, Debug, Clone, Copy)]
pub enum SourceArg {
    /// Back-projected depth pixels (what a depth camera gives).
    Pixels,
    /// The visible particles.
    Particles,
}

#[derive(ValueEnum, Debug, Clone, Copy)]
pub enum VisibilityArg {
    OwnSurface,
    Depth,
}

/// `clothcorr observe S.npz --out O.npz`
#[derive(Args, Debug)]
pub struct ObserveArgs {
    /// State file (`clothcorr sim …` writes them).
    state: PathBuf,
    /// Observation file to write: `depth` (H,W) f32 m, `visible` (N,) bool, `points` (M,3) f32 m,
    /// `point_particle` (M,) i32, `intrinsics` (3,3), `world_from_camera` (4,4).
    #[arg(long)]
    out: PathBuf,
    /// Resample the visible cloud to exactly N points (e.g. 400 or 2000); all points if absent.
    #[arg(long)]
    n: Option<usize>,
    /// Where the points come from.
    #[arg(long, value_enum, default_value = "pixels")]
    source: SourceArg,
    /// Seed of the resampling.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Visibility rule: `own-surface` (depth within --tolerance and the surface seen is the
    /// particle's own) or `depth` (SoftGym's depth test alone).
    #[arg(long, value_enum, default_value = "own-surface")]
    visibility: VisibilityArg,
    /// Visibility depth tolerance, metres (SoftGym: 0.01).
    #[arg(long, default_value_t = 0.01, value_parser = super::finite_f32)]
    tolerance: f32,
    /// Rest spacing of the towel in the state file, metres.
    #[arg(long, default_value_t = clothcorr_sim::PARTICLE_RADIUS, value_parser = super::finite_f32)]
    spacing: f32,
    /// Also write the visible cloud as an ASCII PLY (world frame, metres).
    #[arg(long)]
    ply: Option<PathBuf>,
    /// Also write the visible cloud as a binary little-endian PLY.
    #[arg(long)]
    ply_binary: Option<PathBuf>,
    /// Also write the visible cloud as an `.npy` (M, 3) float32, metres.
    #[arg(long)]
    points_npy: Option<PathBuf>,
    /// Also write the depth image as a 16-bit PNG in millimetres (0: no cloth).
    #[arg(long)]
    depth_png: Option<PathBuf>,
    /// Also write the depth image as an `.npy` (H, W) float32 in metres.
    #[arg(long)]
    depth_npy: Option<PathBuf>,
    /// Also write the camera as JSON ({"width", "height", "intrinsics", "world_from_camera"}),
    /// the file `plan --world-from-camera` and `--camera` read.
    #[arg(long)]
    camera_json: Option<PathBuf>,
    #[command(flatten)]
    camera: CameraArgs,
}

/// `clothcorr render S.npz [MORE.npz …] --out S.png|S.gif`
#[derive(Args, Debug)]
pub struct RenderArgs {
    /// State files. Several with a `.png` output: side by side (e.g. observation goal achieved);
    /// with a `.gif` output: one frame each.
    #[arg(required = true)]
    states: Vec<PathBuf>,
    /// Picture to write, `.png` or `.gif`.
    #[arg(long)]
    out: PathBuf,
    /// Pick point X,Y,Z (m) to mark on the first picture; repeat for a second arm.
    #[arg(long, allow_hyphen_values = true, value_parser = parse_point)]
    pick: Vec<Point3<f32>>,
    /// Place point X,Y,Z (m), one per --pick.
    #[arg(long, allow_hyphen_values = true, value_parser = parse_point)]
    place: Vec<Point3<f32>>,
    /// Milliseconds per GIF frame.
    #[arg(long, default_value_t = 250)]
    frame_ms: u32,
    /// Rest spacing of the towel in the state files, metres.
    #[arg(long, default_value_t = clothcorr_sim::PARTICLE_RADIUS, value_parser = super::finite_f32)]
    spacing: f32,
    #[command(flatten)]
    camera: CameraArgs,
}

/// `clothcorr coverage S.npz [--start S0.npz --goal G.npz]`
#[derive(Args, Debug)]
pub struct CoverageArgs {
    /// State file.
    state: PathBuf,
    /// The flat goal: adds its area A_max and the normalized coverage A / A_max.
    #[arg(long)]
    goal: Option<PathBuf>,
    /// The start of the episode (needs --goal): adds A0 and the normalized improvement.
    #[arg(long, requires = "goal")]
    start: Option<PathBuf>,
    /// Particle radius, metres (SoftGym: 0.00625).
    #[arg(long, default_value_t = clothcorr_sim::PARTICLE_RADIUS, value_parser = super::finite_f32)]
    radius: f32,
    /// Rest spacing of the towel in the state files, metres.
    #[arg(long, default_value_t = clothcorr_sim::PARTICLE_RADIUS, value_parser = super::finite_f32)]
    spacing: f32,
}

fn parse_point(s: &str) -> Result<Point3<f32>, String> {
    let v: Vec<f32> = s
        .split(',')
        .map(|c| c.trim().parse::<f32>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("`{s}` is not X,Y,Z in metres ({e})"))?;
    match v[..] {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok(Point3::new(x, y, z)),
        _ => Err(format!("`{s}` is not X,Y,Z: pass three finite numbers, e.g. --pick=-0.1,0.2,0")),
    }
}

fn load(path: &Path, spacing: f32) -> anyhow::Result<(ClothMesh, ClothState)> {
    check_spacing(spacing)?;
    load_state_npz_with_spacing(path, spacing)
        .with_context(|| format!("loading state file {}", path.display()))
}

pub fn run_observe(args: ObserveArgs) -> anyhow::Result<()> {
    let camera = args.camera.camera()?;
    let (mesh, state) = load(&args.state, args.spacing)?;
    let options = ObserveOptions {
        source: match args.source {
            SourceArg::Pixels => CloudSource::Pixels,
            SourceArg::Particles => CloudSource::Particles,
        },
        n: args.n,
        seed: args.seed,
        visibility: match args.visibility {
            VisibilityArg::OwnSurface => VisibilityRule::OwnSurface { tolerance: args.tolerance },
            VisibilityArg::Depth => VisibilityRule::Depth { tolerance: args.tolerance },
        },
    };
    let t = Instant::now();
    let obs = observe(&camera, &mesh, &state, &options)
        .with_context(|| format!("observing {}", args.state.display()))?;
    let ms = t.elapsed().as_secs_f64() * 1e3;
    save_observation_npz(&args.out, &camera, &obs)
        .with_context(|| format!("writing {}", args.out.display()))?;
    write_exports(&args, &camera, &obs)?;
    let summary = serde_json::json!({
        "out": args.out,
        "width": camera.width(),
        "height": camera.height(),
        "cloth_pixels": obs.depth.covered_pixels(),
        "particles": obs.visible.len(),
        "visible_particles": obs.visible.iter().filter(|&&v| v).count(),
        "points": obs.cloud.len(),
        "observe_ms": ms,
    });
    println!("{summary}");
    Ok(())
}

/// The cloud, depth image and camera in the formats real cameras' software writes (what `plan`
/// reads), as `observe`'s flags ask.
fn write_exports(
    args: &ObserveArgs,
    camera: &PinholeCamera,
    obs: &clothcorr_vision::CameraView,
) -> anyhow::Result<()> {
    use clothcorr_vision::{DepthMap, PlyEncoding, write_depth_png, write_ply};
    let ctx = |p: &Path| format!("writing {}", p.display());
    for (path, encoding) in
        [(&args.ply, PlyEncoding::Ascii), (&args.ply_binary, PlyEncoding::BinaryLittleEndian)]
    {
        if let Some(path) = path {
            write_ply(path, &obs.cloud.points, None, encoding).with_context(|| ctx(path))?;
        }
    }
    if let Some(path) = &args.points_npy {
        let flat: Vec<f32> = obs.cloud.points.iter().flat_map(|p| [p.x, p.y, p.z]).collect();
        let a = ndarray::Array2::from_shape_vec((obs.cloud.len(), 3), flat)?;
        write_npy_atomic(path, &a).with_context(|| ctx(path))?;
    }
    let depth = DepthMap {
        width: obs.depth.width(),
        height: obs.depth.height(),
        depth: obs.depth.depth().to_vec(),
    };
    if let Some(path) = &args.depth_png {
        write_depth_png(path, &depth).with_context(|| ctx(path))?;
    }
    if let Some(path) = &args.depth_npy {
        let a = ndarray::Array2::from_shape_vec((depth.height, depth.width), depth.depth.clone())?;
        write_npy_atomic(path, &a).with_context(|| ctx(path))?;
    }
    if let Some(path) = &args.camera_json {
        let text = serde_json::to_string_pretty(&camera.to_file())?;
        clothcorr_io::write_atomic(path, |f| std::io::Write::write_all(f, text.as_bytes()))
            .with_context(|| ctx(path))?;
    }
    Ok(())
}

/// Writes one `.npy` array, atomically.
fn write_npy_atomic(path: &Path, a: &ndarray::Array2<f32>) -> anyhow::Result<()> {
    use ndarray_npy::WriteNpyExt;
    clothcorr_io::write_atomic(path, |f| a.write_npy(f).map_err(std::io::Error::other))?;
    Ok(())
}

pub fn run_render(args: RenderArgs) -> anyhow::Result<()> {
    if args.pick.len() != args.place.len() {
        bail!(
            "{} --pick but {} --place: pass one --place per --pick",
            args.pick.len(),
            args.place.len()
        );
    }
    let camera = args.camera.camera()?;
    let mut frames = Vec::with_capacity(args.states.len());
    for path in &args.states {
        let (mesh, state) = load(path, args.spacing)?;
        frames.push(
            render_rgb(&camera, &mesh, &state)
                .with_context(|| format!("rendering {}", path.display()))?,
        );
    }
    let marks: Vec<PickPlaceMark> = args
        .pick
        .iter()
        .zip(&args.place)
        .map(|(&pick, &place)| PickPlaceMark { pick, place })
        .collect();
    if let Some(first) = frames.first_mut() {
        draw_pick_place(first, &camera, &marks);
    }
    let ext = args.out.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("gif") => save_gif(&args.out, &frames, args.frame_ms),
        Some("png") => {
            let picture = if frames.len() == 1 { frames.remove(0) } else { tile(&[frames])? };
            save_png(&args.out, &picture)
        }
        _ => bail!("--out {} must end in .png or .gif", args.out.display()),
    }
    .with_context(|| format!("writing {}", args.out.display()))?;
    Ok(())
}

pub fn run_coverage(args: CoverageArgs) -> anyhow::Result<()> {
    let area = |path: &Path| -> anyhow::Result<f32> {
        let (_, state) = load(path, args.spacing)?;
        covered_area(&state.positions, args.radius)
            .with_context(|| format!("covered area of {}", path.display()))
    };
    let a = area(&args.state)?;
    let mut out = serde_json::json!({ "covered_area_m2": a });
    if let Some(goal) = &args.goal {
        let a_max = area(goal)?;
        out["goal_area_m2"] = a_max.into();
        out["normalized_coverage"] = normalized_coverage(a, a_max).into();
        if let Some(start) = &args.start {
            let a0 = area(start)?;
            out["start_area_m2"] = a0.into();
            out["normalized_improvement"] = normalized_improvement(a, a0, a_max).into();
        }
    }
    println!("{out}");
    Ok(())
}

/// `--spacing` must be a particle spacing a towel can have.
fn check_spacing(spacing: f32) -> anyhow::Result<()> {
    if !(spacing.is_finite() && spacing > 1e-4 && spacing < 1.0) {
        anyhow::bail!(
            "--spacing {spacing}: pass the towel's rest particle spacing in metres, between 1e-4 \
             and 1 (the default towel's is 0.00625)"
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spacing_must_be_a_towels() {
        assert!(check_spacing(0.00625).is_ok());
        for bad in [f32::NAN, -0.01, 0.0, f32::INFINITY, 2.0] {
            let err = check_spacing(bad).unwrap_err().to_string();
            assert!(err.contains("--spacing"), "{err}");
        }
    }

    #[test]
    fn parses_points() {
        assert_eq!(parse_point("-0.1,0.2,0").unwrap(), Point3::new(-0.1, 0.2, 0.0));
        assert!(parse_point("1,2").is_err());
        assert!(parse_point("a,b,c").is_err());
        assert!(parse_point("nan,0,0").is_err());
    }
}
