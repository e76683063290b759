//! `clothcorr plan` end to end: on clouds clothcorr renders and writes in each format the plan
//! equals the one from the simulator's own observation; with noise, a tilted table and clutter
//! the cloth is found and the plan stays close; bad files are clear errors.

use std::path::{Path, PathBuf};
use std::process::Command;

use nalgebra::{Isometry3, Point3, Vector3};
use ndarray::Array2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;

fn models() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models")
}

fn clothcorr(dir: &Path, args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_clothcorr"))
        .args(args)
        .current_dir(dir)
        .env("CLOTHCORR_MODELS", models())
        .env("RUST_BACKTRACE", "0")
        .output()
        .expect("the binary runs")
}

fn ok(dir: &Path, args: &[&str]) {
    let out = clothcorr(dir, args);
    assert!(out.status.success(), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

fn fails(dir: &Path, args: &[&str], says: &str) {
    let out = clothcorr(dir, args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains(says),
        "{args:?} should fail with {says:?}: {err}"
    );
}

fn plan(dir: &Path, obs: &str, extra: &[&str], policy: &str) -> Value {
    let json = format!("plan_{}.json", obs.replace(['.', '/'], "_"));
    let mut args =
        vec!["plan", "--obs", obs, "--goal", "goal.npz", "--policy", policy, "--json", &json];
    args.extend_from_slice(extra);
    ok(dir, &args);
    serde_json::from_str(&std::fs::read_to_string(dir.join(&json)).unwrap()).unwrap()
}

fn arm_points(v: &Value, key: &str) -> Vec<Point3<f32>> {
    v[key]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|a| [&a["pick"], &a["place"]])
        .map(|p| {
            let c: Vec<f32> =
                p.as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32).collect();
            Point3::new(c[0], c[1], c[2])
        })
        .collect()
}

/// A flat towel, a corner folded in the goal, and the start's observation in every format.
fn scene() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    ok(d, &["sim", "scene", "flat", "--out", "start.npz"]);
    ok(
        d,
        &[
            "sim",
            "pick-place",
            "--from",
            "start.npz",
            "--pick=-0.147,-0.147,0",
            "--place=0.05,0.05,0",
            "--out",
            "goal.npz",
        ],
    );
    ok(
        d,
        &[
            "observe",
            "start.npz",
            "--out",
            "obs.npz",
            "--ply",
            "obs.ply",
            "--ply-binary",
            "obs_bin.ply",
            "--points-npy",
            "obs.npy",
            "--depth-png",
            "depth.png",
            "--depth-npy",
            "depth.npy",
            "--camera-json",
            "camera.json",
        ],
    );
    dir
}

fn intrinsics(dir: &Path) -> String {
    let cam: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("camera.json")).unwrap()).unwrap();
    let k = &cam["intrinsics"];
    format!("{},{},{},{}", k[0][0], k[1][1], k[0][2], k[1][2])
}

#[test]
fn every_format_plans_as_the_simulators_observation_does() {
    let dir = scene();
    let d = dir.path();
    for policy in ["ffan-corrnet", "hac-fold-estimated"] {
        // The state file is observed through the same camera the simulator's observation uses.
        let reference = plan(d, "start.npz", &[], policy);
        assert_eq!(reference["decision"], "act");
        assert_eq!(reference["obs"]["format"], "state-npz");
        let expected = arm_points(&reference, "arms");
        for obs in ["obs.npz", "obs.ply", "obs_bin.ply", "obs.npy"] {
            let got = plan(d, obs, &["--table", "given"], policy);
            assert_eq!(arm_points(&got, "arms"), expected, "{policy} on {obs}");
        }
        let k = intrinsics(d);
        let posed = ["--intrinsics", &k, "--world-from-camera", "camera.json"];
        let got = plan(d, "depth.npy", &posed, policy);
        assert_eq!(got["obs"]["table"], "given", "a posed depth image is in the world frame");
        assert_eq!(arm_points(&got, "arms"), expected, "{policy} on depth.npy");
        // Millimetre depth is rounded: the cloud moves by up to 0.5 mm along the rays.
        let got = plan(d, "depth.png", &posed, policy);
        for (a, b) in arm_points(&got, "arms").iter().zip(&expected) {
            assert!((a - b).norm() < 0.02, "{policy} on depth.png: {a} vs {b}");
        }
    }
}

#[test]
fn a_tilted_table_with_clutter_is_levelled_and_the_cloth_kept() {
    let dir = scene();
    tilted_table(dir.path(), 0.0, 0.005);
}

#[test]
fn a_tilted_noisy_table_with_clutter_is_levelled_and_the_cloth_kept() {
    let dir = scene();
    tilted_table(dir.path(), 2e-4, 0.04);
}

/// The start's cloud on a tilted table beside a box, with uniform noise of `noise` m on every
/// coordinate; the plan's picks and places must land within `tolerance` m of the reference's.
fn tilted_table(d: &Path, noise: f32, tolerance: f32) {
    let reference = plan(d, "start.npz", &[], "ffan-corrnet");
    let cloth: Array2<f32> = ndarray_npy::read_npy(d.join("obs.npy")).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut world: Vec<Point3<f32>> =
        cloth.rows().into_iter().map(|r| Point3::new(r[0], r[1], r[2])).collect();
    let cloth_points = world.len();
    // A 1.2 m table on a 4 mm grid, and a 6 cm box standing on it beside the towel.
    world.extend(
        (0..300 * 300).map(|k| {
            Point3::new((k % 300) as f32 * 0.004 - 0.6, (k / 300) as f32 * 0.004 - 0.6, 0.0)
        }),
    );
    let clutter: Vec<Point3<f32>> = (0..15 * 15 * 3)
        .map(|k| {
            let (i, j, face) = (k % 15, (k / 15) % 15, k / 225);
            let (a, b) = (i as f32 * 0.004, j as f32 * 0.004);
            match face {
                0 => Point3::new(0.35 + a, 0.35 + b, 0.06),
                1 => Point3::new(0.35 + a, 0.35, b + 0.004),
                _ => Point3::new(0.35, 0.35 + a, b + 0.004),
            }
        })
        .collect();
    world.extend(&clutter);
    // Tilted by 25° about x and seen from 0.7 m along the table's normal: the levelled frame is
    // the world frame again.
    let rotation =
        nalgebra::UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 25f32.to_radians());
    let input_from_world = Isometry3::from_parts((rotation * Vector3::z() * 0.7).into(), rotation);
    let noisy: Vec<f32> = world
        .iter()
        .flat_map(|p| {
            let q = input_from_world * p;
            let n = Vector3::from_fn(|_, _| rng.random_range(-1.0f32..1.0) * noise);
            let q = q + n;
            [q.x, q.y, q.z]
        })
        .collect();
    let a = Array2::from_shape_vec((world.len(), 3), noisy).unwrap();
    ndarray_npy::write_npy(d.join("scene.npy"), &a).unwrap();
    let got = plan(d, "scene.npy", &[], "ffan-corrnet");
    let obs = &got["obs"];
    assert_eq!(obs["table"], "detect");
    let kept = obs["points_kept"].as_u64().unwrap() as usize;
    assert!(
        kept.abs_diff(cloth_points) <= cloth_points / 100,
        "kept {kept} of {cloth_points} cloth points"
    );
    assert!(obs["clusters"].as_u64().unwrap() >= 2, "the box is its own cluster: {obs}");
    assert!(obs["removed_clutter"].as_u64().unwrap() as usize >= clutter.len() / 2, "{obs}");
    let n = &obs["table_fit"]["normal"];
    let normal =
        Vector3::new(n[0].as_f64().unwrap(), n[1].as_f64().unwrap(), n[2].as_f64().unwrap());
    assert!(normal.cast::<f32>().dot(&(rotation * Vector3::z())) > 0.9999, "table normal {normal}");
    // The action in the file's frame is the reference's, carried into that frame.
    let expected: Vec<Point3<f32>> =
        arm_points(&reference, "arms").iter().map(|p| input_from_world * p).collect();
    for (a, b) in arm_points(&got, "arms").iter().zip(&expected) {
        eprintln!("noise {noise}: {:.1} mm from the reference", (a - b).norm() * 1e3);
        assert!((a - b).norm() < tolerance, "{a} vs {b}");
    }
}

#[test]
fn bad_inputs_are_clear_errors() {
    let dir = scene();
    let d = dir.path();
    let goal = ["--goal", "goal.npz", "--policy", "ffan-corrnet"];
    let with = |obs: &str| -> Vec<String> {
        ["plan", "--obs", obs].iter().chain(&goal).map(|s| s.to_string()).collect()
    };
    let run_fails = |obs: &str, extra: &[&str], says: &str| {
        let mut args = with(obs);
        args.extend(extra.iter().map(|s| s.to_string()));
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        fails(d, &args, says);
    };
    std::fs::write(d.join("empty.ply"), "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nend_header\n").unwrap();
    run_fails("empty.ply", &[], "no vertices");
    std::fs::write(d.join("junk.ply"), "not a ply").unwrap();
    run_fails("junk.ply", &[], "not a PLY");
    run_fails("depth.png", &[], "needs --intrinsics");
    run_fails("depth.png", &["--intrinsics", "nan,1,1,1"], "finite");
    run_fails("missing.ply", &[], "cannot read");
    run_fails("obs.txt", &[], "unknown extension");
    // A flat cloth with no table around it is one plane: the table cannot be told from it.
    run_fails("obs.ply", &["--table", "detect"], "--table given");
    run_fails("obs.ply", &["--table", "given", "--crop", "1,1,0,2,2,1"], "crop");
    run_fails("obs.ply", &["--table", "given", "--crop", "1,1,0,0,0,1"], "at most its max");
    let mut privileged =
        vec!["plan", "--obs", "obs.ply", "--goal", "goal.npz", "--policy", "hac-fold-gt"];
    privileged.extend(["--table", "given"]);
    fails(d, &privileged, "which a real camera does not give");
}
