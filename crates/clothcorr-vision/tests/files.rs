//! Files written by the vision crate read back with the keys, shapes and frames documented.

use clothcorr_sim::{ClothMesh, ClothState};
use clothcorr_vision::{
    ObserveOptions, PinholeCamera, observe, render_rgb, save_episode_gif, save_observation_npz,
    save_png,
};
use image::AnimationDecoder;
use image::codecs::gif::GifDecoder;
use ndarray::{Array1, Array2};
use ndarray_npy::NpzReader;

fn towel() -> (ClothMesh, ClothState) {
    let mesh = ClothMesh::grid(12, 12, 0.02).unwrap();
    let state = ClothState::flat(&mesh, 0.005);
    (mesh, state)
}

#[test]
fn observation_npz_has_the_documented_keys() {
    let (mesh, state) = towel();
    let cam = PinholeCamera::fabricflownet();
    let obs = observe(&cam, &mesh, &state, &ObserveOptions { n: Some(50), ..Default::default() })
        .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("o.npz");
    save_observation_npz(&path, &cam, &obs).unwrap();
    let mut npz = NpzReader::new(std::fs::File::open(&path).unwrap()).unwrap();
    let depth: Array2<f32> = npz.by_name("depth").unwrap();
    assert_eq!(depth.dim(), (200, 200));
    assert_eq!(depth.iter().filter(|&&d| d > 0.0).count(), obs.depth.covered_pixels());
    let visible: Array1<bool> = npz.by_name("visible").unwrap();
    assert_eq!(visible.len(), 144);
    let points: Array2<f32> = npz.by_name("points").unwrap();
    assert_eq!(points.dim(), (50, 3));
    let particle: Array1<i32> = npz.by_name("point_particle").unwrap();
    assert_eq!(particle.len(), 50);
    assert!(particle.iter().all(|&k| (0..144).contains(&k)));
    let k: Array2<f32> = npz.by_name("intrinsics").unwrap();
    assert_eq!(k[(2, 2)], 1.0);
    let t: Array2<f32> = npz.by_name("world_from_camera").unwrap();
    assert!((t[(2, 3)] - 0.65).abs() < 1e-6);
}

#[test]
fn gif_has_one_frame_per_state_and_png_decodes() {
    let (mesh, flat) = towel();
    let mut lifted = flat.clone();
    for p in lifted.positions.iter_mut().take(12) {
        p.z += 0.05;
    }
    let cam = PinholeCamera::fabricflownet().with_resolution(64, 64).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let gif = dir.path().join("e.gif");
    save_episode_gif(&gif, &cam, &mesh, &[flat.clone(), lifted, flat.clone()], 100).unwrap();
    let decoder =
        GifDecoder::new(std::io::BufReader::new(std::fs::File::open(&gif).unwrap())).unwrap();
    assert_eq!(decoder.into_frames().collect_frames().unwrap().len(), 3);
    let png = dir.path().join("s.png");
    let img = render_rgb(&cam, &mesh, &flat).unwrap();
    save_png(&png, &img).unwrap();
    assert_eq!(image::open(&png).unwrap().to_rgb8(), img);
    assert!(save_episode_gif(&gif, &cam, &mesh, &[], 100).is_err());
}
