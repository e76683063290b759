//! HAC-Cloth's learning curves: a CSV with one row per round and a PNG of four panels
//! (return, final distance to the goal in training and validation, critic loss, mean Q).

use std::path::Path;

use image::{Rgb, RgbImage};
use serde::{Deserialize, Serialize};

use crate::RlError;

/// One round of a run (`hac_*_curve.csv`'s columns, in this order).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CurveRow {
    /// Rounds done.
    pub round: usize,
    /// Environment steps so far.
    pub env_steps: u64,
    /// TD3 updates so far.
    pub updates: u64,
    /// Whether the demonstrator acted this round.
    pub demo: bool,
    /// Mean return of the round's episodes (cm of distance removed).
    pub train_return: f32,
    /// Mean distance to the goal at the round's end, mm.
    pub train_final_mm: f32,
    /// Mean critic loss of the round's updates.
    pub critic_loss: Option<f32>,
    /// Mean actor loss of the round's actor updates.
    pub actor_loss: Option<f32>,
    /// Mean Q1 of the sampled transitions.
    pub q_mean: Option<f32>,
    /// Mean final distance of the greedy validation episodes, mm.
    pub eval_final_mm: Option<f32>,
    /// Mean normalized improvement of the covered area of the validation episodes.
    pub eval_ni: Option<f32>,
    /// Seconds of training so far.
    pub seconds: f64,
}

const HEADER: &str = "round,env_steps,updates,demo,train_return,train_final_mm,critic_loss,actor_loss,q_mean,eval_final_mm,eval_ni,seconds";

fn opt(v: Option<f32>) -> String {
    v.map(|v| format!("{v:.6}")).unwrap_or_default()
}

/// Writes the CSV and the PNG atomically.
pub fn write_curves(csv: &Path, png: &Path, rows: &[CurveRow]) -> Result<(), RlError> {
    let mut text = String::from(HEADER);
    text.push('\n');
    for r in rows {
        text.push_str(&format!(
            "{},{},{},{},{:.6},{:.4},{},{},{},{},{},{:.1}\n",
            r.round,
            r.env_steps,
            r.updates,
            u8::from(r.demo),
            r.train_return,
            r.train_final_mm,
            opt(r.critic_loss),
            opt(r.actor_loss),
            opt(r.q_mean),
            opt(r.eval_final_mm),
            opt(r.eval_ni),
            r.seconds
        ));
    }
    clothcorr_io::write_atomic(csv, |f| std::io::Write::write_all(f, text.as_bytes()))
        .map_err(|e| RlError::io(csv, e))?;
    write_png(png, &draw(rows))
}

/// Writes `panels` as one PNG atomically, two panels per row (320 × 200 pixels each): each
/// panel holds up to two lines of (x, y) points, blue then red, on linear axes spanning the
/// panel's own points; no text (keep the numbers beside it). The learning curves and
/// `clothcorr sim soak`'s worst values are drawn with it.
pub fn write_panels_png(png: &Path, panels: &[Vec<Vec<(f64, f64)>>]) -> Result<(), RlError> {
    write_png(png, &panels_image(panels))
}

fn write_png(png: &Path, img: &RgbImage) -> Result<(), RlError> {
    clothcorr_io::write_atomic(png, |f| {
        img.write_to(f, image::ImageFormat::Png).map_err(std::io::Error::other)
    })
    .map_err(|e| RlError::io(png, e))
}

const PANEL_W: u32 = 320;
const PANEL_H: u32 = 200;
const M: u32 = 16;

/// Four panels, 2 × 2: return (blue); final distance, train (blue) and validation (red);
/// critic loss (blue); mean Q (blue). Linear y from each panel's own range; no text (the CSV
/// holds the numbers).
fn draw(rows: &[CurveRow]) -> RgbImage {
    let series: [Vec<Vec<(f64, f64)>>; 4] = [
        vec![rows.iter().map(|r| (r.round as f64, r.train_return as f64)).collect()],
        vec![
            rows.iter().map(|r| (r.round as f64, r.train_final_mm as f64)).collect(),
            rows.iter()
                .filter_map(|r| r.eval_final_mm.map(|v| (r.round as f64, v as f64)))
                .collect(),
        ],
        vec![
            rows.iter().filter_map(|r| r.critic_loss.map(|v| (r.round as f64, v as f64))).collect(),
        ],
        vec![rows.iter().filter_map(|r| r.q_mean.map(|v| (r.round as f64, v as f64))).collect()],
    ];
    panels_image(&series)
}

/// The panels two per row, as [`write_panels_png`] draws them.
fn panels_image(panels: &[Vec<Vec<(f64, f64)>>]) -> RgbImage {
    let rows = panels.len().div_ceil(2).max(1) as u32;
    let mut img = RgbImage::from_pixel(2 * PANEL_W, rows * PANEL_H, Rgb([255, 255, 255]));
    for (p, lines) in panels.iter().enumerate() {
        let (ox, oy) = ((p as u32 % 2) * PANEL_W, (p as u32 / 2) * PANEL_H);
        panel(&mut img, ox, oy, lines);
    }
    img
}

fn panel(img: &mut RgbImage, ox: u32, oy: u32, lines: &[Vec<(f64, f64)>]) {
    let grey = Rgb([190, 190, 190]);
    let (x0, x1, y0, y1) = (ox + M, ox + PANEL_W - M, oy + M, oy + PANEL_H - M);
    for x in x0..=x1 {
        img.put_pixel(x, y0, grey);
        img.put_pixel(x, y1, grey);
    }
    for y in y0..=y1 {
        img.put_pixel(x0, y, grey);
        img.put_pixel(x1, y, grey);
    }
    let pts: Vec<(f64, f64)> =
        lines.iter().flatten().copied().filter(|(x, y)| x.is_finite() && y.is_finite()).collect();
    if pts.len() < 2 {
        return;
    }
    let (xa, xb) =
        pts.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.0), b.max(p.0)));
    let (ya, yb) =
        pts.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.1), b.max(p.1)));
    let (xs, ys) = ((xb - xa).max(1e-9), (yb - ya).max(1e-9));
    let to = |(x, y): (f64, f64)| {
        let px = x0 as f64 + (x - xa) / xs * (x1 - x0) as f64;
        let py = y1 as f64 - (y - ya) / ys * (y1 - y0) as f64;
        (px, py)
    };
    let colours = [Rgb([40, 90, 200]), Rgb([210, 50, 40])];
    for (line, colour) in lines.iter().zip(colours) {
        for w in line.windows(2) {
            let (a, b) = (to(w[0]), to(w[1]));
            let steps = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
            for s in 0..=steps {
                let t = s as f64 / steps as f64;
                let (x, y) = (a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1));
                if x >= 0.0 && y >= 0.0 && (x as u32) < img.width() && (y as u32) < img.height() {
                    img.put_pixel(x as u32, y as u32, colour);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn panels_are_drawn_two_per_row() {
        let line: Vec<(f64, f64)> = (0..50).map(|i| (i as f64, (i as f64).sin())).collect();
        let other: Vec<(f64, f64)> = line.iter().map(|&(x, y)| (x, 2.0 + y)).collect();
        let three = vec![vec![line.clone()], vec![line.clone(), other], vec![line]];
        let img = panels_image(&three);
        assert_eq!((img.width(), img.height()), (2 * PANEL_W, 2 * PANEL_H));
        // Blue and red ink in the second panel, nothing in the empty fourth one.
        let ink = |x0: u32, y0: u32, c: Rgb<u8>| {
            (x0..x0 + PANEL_W).any(|x| (y0..y0 + PANEL_H).any(|y| *img.get_pixel(x, y) == c))
        };
        assert!(ink(PANEL_W, 0, Rgb([40, 90, 200])) && ink(PANEL_W, 0, Rgb([210, 50, 40])));
        assert!(!ink(PANEL_W, PANEL_H, Rgb([40, 90, 200])));
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.png");
        write_panels_png(&path, &three).unwrap();
        assert!(std::fs::metadata(&path).unwrap().len() > 100);
    }
}
