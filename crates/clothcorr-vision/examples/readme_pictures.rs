//! Makes the README's pictures: a flat, a corner-folded and a crumpled 48 × 48 towel seen by
//! FabricFlowNet's camera, and an observation | goal | achieved report row.
//! `cargo run --release -p clothcorr-vision --example readme_pictures -- docs/img`

use std::path::PathBuf;

use clothcorr_sim::{ClothSim, PickPlace, SimParams, TowelParams, scene};
use clothcorr_vision::{
    PickPlaceMark, PinholeCamera, ReportRow, covered_area, render_report, render_rgb, save_png,
};
use nalgebra::Point3;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| "docs/img".into()));
    let towel = TowelParams::default();
    let params = SimParams::default();
    let mut sim = ClothSim::flat(&towel, params.clone())?;
    let mesh = sim.mesh().clone();
    let flat = sim.state();
    let c = 23.5 * towel.spacing;
    let (pick, place) = (Point3::new(-c, -c, 0.0), Point3::new(c, c, 0.0));
    sim.pick_place(&PickPlace::one_arm(pick, place))?;
    let folded = sim.state();
    let crumpled = scene::crumple(&towel, &params, 1)?;
    let camera = PinholeCamera::fabricflownet();
    for (name, state) in [("flat", &flat), ("folded", &folded), ("crumpled", &crumpled)] {
        let path = dir.join(format!("{name}.png"));
        save_png(&path, &render_rgb(&camera, &mesh, state)?)?;
        let area = covered_area(&state.positions, clothcorr_sim::PARTICLE_RADIUS)?;
        println!("{}: covered area {area:.5} m²", path.display());
    }
    let marks = [PickPlaceMark { pick, place }];
    let row = ReportRow { observation: &flat, goal: &folded, achieved: &folded, actions: &marks };
    let path = dir.join("report_row.png");
    save_png(&path, &render_report(&camera, &mesh, &[row])?)?;
    println!("{}", path.display());
    Ok(())
}
