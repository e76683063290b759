//! Fold accuracy for tuning: the corner fold and the two-arm half fold of the physics tests,
//! each over perturbed place points, with the corner errors (mm), whether the towel settled and
//! the CPU time. Parameters can be overridden with JSON in `SIM`, e.g. `SIM='{"substeps":8}'`:
//! `cargo run --release -p clothcorr-sim --example fold_accuracy`.

use std::time::Instant;

use clothcorr_sim::{Arm, ClothSim, PickPlace, SimParams, TowelParams};
use nalgebra::Point3;

fn corner_error(sim: &ClothSim, particle: usize, place: Point3<f32>) -> f32 {
    let c = sim.state().positions[particle];
    ((c.x - place.x).powi(2) + (c.y - place.y).powi(2)).sqrt() * 1e3
}

fn main() {
    let json = std::env::var("SIM").unwrap_or_else(|_| "{}".into());
    let params: SimParams = serde_json::from_str(&json).expect("SIM must be SimParams JSON");
    let start = ClothSim::flat(&TowelParams::default(), params).expect("valid parameters");
    let mut all = Vec::new();
    let mut ms = Vec::new();
    for (dx, dy) in [(0.0f32, 0.0f32), (0.002, -0.001), (-0.003, 0.002), (0.001, 0.003)] {
        let mut sim = start.clone();
        let place = Point3::new(0.147 + dx, 0.147 + dy, 0.0);
        let t = Instant::now();
        let r = sim.pick_place(&PickPlace::one_arm(Point3::new(-0.147, -0.147, 0.0), place));
        ms.push(t.elapsed().as_secs_f64() * 1e3);
        let r = r.expect("in-workspace action");
        let e = corner_error(&sim, 0, place);
        all.push(e);
        println!(
            "corner fold ({dx:+.3},{dy:+.3}): error {e:5.1} mm, settled {} ({:.3} m/s), {} steps",
            r.settled, r.final_max_speed, r.steps_simulated
        );
    }
    for d in [0.0f32, 0.002, -0.002, 0.001] {
        let mut sim = start.clone();
        let arms = [
            Arm {
                pick: Point3::new(-0.147, -0.147, 0.0),
                place: Point3::new(-0.147 + d, 0.147, 0.0),
            },
            Arm {
                pick: Point3::new(0.147, -0.147, 0.0),
                place: Point3::new(0.147, 0.147 - d, 0.0),
            },
        ];
        let t = Instant::now();
        let r = sim.pick_place(&PickPlace::two_arms(arms[0], arms[1]));
        ms.push(t.elapsed().as_secs_f64() * 1e3);
        let r = r.expect("in-workspace action");
        let (e0, e1) =
            (corner_error(&sim, 0, arms[0].place), corner_error(&sim, 47, arms[1].place));
        all.extend([e0, e1]);
        println!(
            "half fold {d:+.3}: errors {e0:5.1} {e1:5.1} mm, settled {} ({:.3} m/s), {} steps",
            r.settled, r.final_max_speed, r.steps_simulated
        );
    }
    let worst = all.iter().copied().fold(0.0f32, f32::max);
    let mean = all.iter().sum::<f32>() / all.len() as f32;
    ms.sort_by(f64::total_cmp);
    println!(
        "mean error {mean:.1} mm, worst {worst:.1} mm, median wall {:.0} ms",
        ms[ms.len() / 2]
    );
}
