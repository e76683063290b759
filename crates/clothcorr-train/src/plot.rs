//! Loss curves as a PNG: train (blue) and validation (red) loss against step, log-scaled y, on a
//! white 640 × 400 canvas with a grey frame and one grey line per decade. No text (the CSV
//! beside it holds the numbers).

use std::path::Path;

use image::{Rgb, RgbImage};

use super::LossRow;

const W: u32 = 640;
const H: u32 = 400;
const MARGIN: u32 = 30;

/// Writes the curve to `path` atomically.
pub fn write_loss_png(path: &Path, curve: &[LossRow]) -> std::io::Result<()> {
    let img = draw(curve);
    clothcorr_io::write_atomic(path, |f| {
        img.write_to(f, image::ImageFormat::Png).map_err(std::io::Error::other)
    })
}

fn draw(curve: &[LossRow]) -> RgbImage {
    let mut img = RgbImage::from_pixel(W, H, Rgb([255, 255, 255]));
    let grey = Rgb([190, 190, 190]);
    let (x0, x1, y0, y1) = (MARGIN, W - MARGIN, MARGIN, H - MARGIN);
    for x in x0..=x1 {
        img.put_pixel(x, y0, grey);
        img.put_pixel(x, y1, grey);
    }
    for y in y0..=y1 {
        img.put_pixel(x0, y, grey);
        img.put_pixel(x1, y, grey);
    }
    let values: Vec<f64> =
        curve.iter().flat_map(|r| [r.train, r.val]).filter(|v| v.is_finite() && *v > 0.0).collect();
    if curve.is_empty() || values.is_empty() {
        return img;
    }
    let lo = values.iter().copied().fold(f64::INFINITY, f64::min).log10().floor();
    let hi = values.iter().copied().fold(f64::NEG_INFINITY, f64::max).log10().ceil().max(lo + 1.0);
    let max_step = curve.iter().map(|r| r.step).max().unwrap_or(1).max(1) as f64;
    let px = |step: usize| x0 as f64 + (x1 - x0) as f64 * step as f64 / max_step;
    let py = |v: f64| y1 as f64 - (y1 - y0) as f64 * (v.log10() - lo) / (hi - lo);
    let mut decade = lo + 1.0;
    while decade < hi {
        let y = py(10f64.powf(decade)).round() as u32;
        for x in (x0..x1).step_by(4) {
            img.put_pixel(x, y, grey);
        }
        decade += 1.0;
    }
    for (colour, pick) in [(Rgb([30, 90, 220]), 0), (Rgb([220, 40, 40]), 1)] {
        let pts: Vec<(f64, f64)> = curve
            .iter()
            .map(|r| (r.step, if pick == 0 { r.train } else { r.val }))
            .filter(|(_, v)| v.is_finite() && *v > 0.0)
            .map(|(s, v)| (px(s), py(v)))
            .collect();
        for w in pts.windows(2) {
            line(&mut img, w[0], w[1], colour);
        }
        for &(x, y) in &pts {
            dot(&mut img, x, y, colour);
        }
    }
    img
}

fn dot(img: &mut RgbImage, x: f64, y: f64, c: Rgb<u8>) {
    for dx in -1i64..=1 {
        for dy in -1i64..=1 {
            let (px, py) = (x.round() as i64 + dx, y.round() as i64 + dy);
            if px >= 0 && py >= 0 && (px as u32) < img.width() && (py as u32) < img.height() {
                img.put_pixel(px as u32, py as u32, c);
            }
        }
    }
}

fn line(img: &mut RgbImage, a: (f64, f64), b: (f64, f64), c: Rgb<u8>) {
    let steps = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
    for k in 0..=steps {
        let t = k as f64 / steps as f64;
        let (x, y) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
        if x >= 0.0 && y >= 0.0 && (x as u32) < img.width() && (y as u32) < img.height() {
            img.put_pixel(x as u32, y as u32, c);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn curve_is_drawn_in_both_colours() {
        let curve: Vec<LossRow> = (1..=5)
            .map(|k| LossRow {
                step: k * 10,
                train: 1.0 / k as f64,
                val: 2.0 / k as f64,
                val_mm: 0.0,
                seconds: 0.0,
            })
            .collect();
        let img = draw(&curve);
        let count = |c: [u8; 3]| img.pixels().filter(|p| p.0 == c).count();
        assert!(count([30, 90, 220]) > 100 && count([220, 40, 40]) > 100);
        assert_eq!(draw(&[]).pixels().filter(|p| p.0 == [30, 90, 220]).count(), 0);
    }
}
