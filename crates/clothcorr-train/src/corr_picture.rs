//! The thesis' Fig. 5.8 as a picture: per pair, the observation, the goal and CorrNet's
//! correspondences beside the true ones, seen from above.
//!
//! Every observed point gets a colour from its position (red grows with x, green with y, over
//! the observation's extent); the third panel draws each point where CorrNet sends it
//! (point + predicted flow) in that colour over the grey goal cloud, the fourth where its
//! label sends it. Where the two panels' colours agree, the correspondences are right.

use std::path::Path;

use burn::tensor::Device;
use clothcorr_nets::models::{CorrNet, CorrNetConfig};
use clothcorr_tasks::CorrData;
use image::{Rgb, RgbImage};

use crate::TrainError;
use crate::corrnet::{Dihedral, forward, inputs};
use crate::tensors::host;

const PANEL: u32 = 240;
const GAP: u32 = 6;
/// Half the side of the square of the table each panel shows, m.
const HALF_VIEW_M: f32 = 0.3;

fn to_pixel(x: f32, y: f32) -> Option<(u32, u32)> {
    let u = ((x / HALF_VIEW_M + 1.0) * 0.5 * PANEL as f32).floor();
    // Image rows grow downwards, y upwards.
    let v = ((1.0 - y / HALF_VIEW_M) * 0.5 * PANEL as f32).floor();
    (u >= 0.0 && v >= 0.0 && u < PANEL as f32 && v < PANEL as f32).then_some((u as u32, v as u32))
}

fn dot(img: &mut RgbImage, x0: u32, x: f32, y: f32, colour: Rgb<u8>, radius: i64) {
    let Some((u, v)) = to_pixel(x, y) else { return };
    for du in -radius..=radius {
        for dv in -radius..=radius {
            let (a, b) = (u as i64 + du, v as i64 + dv);
            if (0..PANEL as i64).contains(&a) && (0..PANEL as i64).contains(&b) {
                img.put_pixel(x0 + a as u32, b as u32, colour);
            }
        }
    }
}

/// Writes the picture of pairs `pairs` of `data` (one row each) to `path` (PNG, atomically).
pub fn write_corr_picture(
    model: &CorrNet,
    config: &CorrNetConfig,
    data: &CorrData,
    pairs: &[usize],
    path: &Path,
) -> Result<(), TrainError> {
    let device = Device::default();
    let width = 4 * PANEL + 3 * GAP;
    let height = pairs.len() as u32 * (PANEL + GAP);
    let mut img = RgbImage::from_pixel(width, height.max(1), Rgb([255, 255, 255]));
    for (row, &k) in pairs.iter().enumerate() {
        let sample = &data.samples[k];
        let input = inputs(sample, config, 0, Dihedral::IDENTITY, &data.dir)?;
        let pred = host(forward(model, config, std::slice::from_ref(&input), &device)?)?;
        let obs = &input.obs;
        let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
        for p in obs.chunks_exact(3) {
            for a in 0..2 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        let colour = |p: &[f32]| {
            let t = |a: usize| ((p[a] - lo[a]) / (hi[a] - lo[a]).max(1e-6)).clamp(0.0, 1.0);
            Rgb([(40.0 + 215.0 * t(0)) as u8, (40.0 + 215.0 * t(1)) as u8, 110])
        };
        let mut panel = RgbImage::from_pixel(width, PANEL, Rgb([255, 255, 255]));
        let x0 = |i: u32| i * (PANEL + GAP);
        for g in sample.goal.chunks_exact(3) {
            for i in 1..4 {
                dot(&mut panel, x0(i), g[0], g[1], Rgb([200, 200, 200]), 1);
            }
        }
        for ((p, f), t) in
            obs.chunks_exact(3).zip(pred.chunks_exact(3)).zip(input.flow.chunks_exact(3))
        {
            let c = colour(p);
            dot(&mut panel, x0(0), p[0], p[1], c, 1);
            dot(&mut panel, x0(2), p[0] + f[0], p[1] + f[1], c, 1);
            dot(&mut panel, x0(3), p[0] + t[0], p[1] + t[1], c, 1);
        }
        image::imageops::replace(&mut img, &panel, 0, i64::from(row as u32 * (PANEL + GAP)));
    }
    clothcorr_io::write_atomic(path, |f| {
        img.write_to(f, image::ImageFormat::Png).map_err(std::io::Error::other)
    })
    .map_err(|source| TrainError::Write { path: path.to_owned(), source })
}
