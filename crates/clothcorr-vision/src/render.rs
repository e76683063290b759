//! Pictures for people: RGB renders of a state, side-by-side report grids, animated GIFs.

use std::io::{BufWriter, Write};
use std::path::Path;

use clothcorr_sim::{ClothMesh, ClothState};
use image::codecs::gif::{GifEncoder, Repeat};
use image::{Delay, Frame, ImageFormat, Rgb, RgbImage, RgbaImage};
use nalgebra::{Point3, Vector3};

use crate::{DepthImage, DepthRenderer, NO_FACE, PinholeCamera, VisionError};

/// Colour of the side of the cloth that faces +z in the flat rest pose (the top).
pub const TOP_COLOUR: [u8; 3] = [52, 108, 196];
/// Colour of the underside, so that folds show.
pub const UNDERSIDE_COLOUR: [u8; 3] = [232, 146, 48];
/// The table.
pub const TABLE_COLOUR: [u8; 3] = [150, 150, 150];
/// Above the horizon (oblique cameras only).
pub const SKY_COLOUR: [u8; 3] = [236, 238, 242];
const GAP_COLOUR: [u8; 3] = [255, 255, 255];
const PICK_COLOUR: [u8; 3] = [220, 30, 30];
const PLACE_COLOUR: [u8; 3] = [40, 200, 60];
const ARROW_COLOUR: [u8; 3] = [250, 230, 40];

/// Renders `state` as an RGB picture: the two sides of the cloth in [`TOP_COLOUR`] and
/// [`UNDERSIDE_COLOUR`], Lambert-shaded by the interpolated vertex normal under a fixed light,
/// on a grey table.
pub fn render_rgb(
    camera: &PinholeCamera,
    mesh: &ClothMesh,
    state: &ClothState,
) -> Result<RgbImage, VisionError> {
    let mut depth = DepthImage::new(camera.width(), camera.height());
    DepthRenderer::new().render_into(camera, mesh, state, &mut depth)?;
    let pos = &state.positions;

    let face_normal = |f: &[u32; 3]| {
        let [a, b, c] = f.map(|i| pos[i as usize]);
        (b - a).cross(&(c - a))
    };
    // Area-weighted vertex normals (unnormalised face normals summed), oriented to the top side.
    let mut vertex_normal = vec![Vector3::<f32>::zeros(); pos.len()];
    for f in &mesh.faces {
        let n = face_normal(f);
        for &i in f {
            vertex_normal[i as usize] += n;
        }
    }
    let light = Vector3::new(0.35, -0.45, 1.0).normalize();
    let eye = camera.eye();
    let mut img = RgbImage::new(camera.width() as u32, camera.height() as u32);
    for (px, &f) in depth.face().iter().enumerate() {
        let (u, v) = ((px % camera.width()) as f32, (px / camera.width()) as f32);
        let colour = if f == NO_FACE {
            background(camera, u, v)
        } else {
            let face = &mesh.faces[f as usize];
            let p = camera.back_project(u, v, depth.depth()[px]);
            let n_face = face_normal(face);
            let top = n_face.dot(&(eye - p)) > 0.0;
            let w = barycentric(face.map(|i| pos[i as usize]), p);
            let mut n = face
                .iter()
                .zip(w)
                .map(|(&i, wi)| vertex_normal[i as usize] * wi)
                .sum::<Vector3<f32>>();
            if n.dot(&n_face) < 0.0 || n.norm_squared() == 0.0 {
                n = n_face;
            }
            let n = n.try_normalize(1e-20).unwrap_or(Vector3::z());
            // Shade the side facing the camera: flip the normal for the underside.
            let n = if top { n } else { -n };
            let shade = 0.35 + 0.65 * n.dot(&light).abs();
            let base = if top { TOP_COLOUR } else { UNDERSIDE_COLOUR };
            base.map(|c| (c as f32 * shade).round().clamp(0.0, 255.0) as u8)
        };
        img.put_pixel((px % camera.width()) as u32, (px / camera.width()) as u32, Rgb(colour));
    }
    Ok(img)
}

/// One pick-and-place arm to mark on a picture: a red dot at `pick`, a green ring at `place` and a
/// yellow line between them (world coordinates).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PickPlaceMark {
    /// Where the arm picks, world coordinates, metres.
    pub pick: Point3<f32>,
    /// Where the arm places, world coordinates, metres.
    pub place: Point3<f32>,
}

/// Draws `marks` onto `img` (rendered by `camera`); marks outside the image are clipped.
pub fn draw_pick_place(img: &mut RgbImage, camera: &PinholeCamera, marks: &[PickPlaceMark]) {
    let radius = (img.width().min(img.height()) as f32 / 40.0).max(2.0);
    for m in marks {
        let (Some((a, _)), Some((b, _))) = (camera.project(&m.pick), camera.project(&m.place))
        else {
            continue;
        };
        draw_line(img, (a.x, a.y), (b.x, b.y), ARROW_COLOUR);
        draw_disc(img, (b.x, b.y), radius, radius * 0.55, PLACE_COLOUR);
        draw_disc(img, (a.x, a.y), radius, 0.0, PICK_COLOUR);
    }
}

/// A point cloud as `camera` sees it, splatted point by point (nearer points over farther ones)
/// in `colour`, brighter the higher above the table (full at 5 cm), on the table's grey: a
/// picture of what a real camera gave, where no mesh is known.
pub fn render_cloud(camera: &PinholeCamera, points: &[Point3<f32>], colour: [u8; 3]) -> RgbImage {
    let (w, h) = (camera.width(), camera.height());
    let mut img = RgbImage::from_pixel(w as u32, h as u32, Rgb(TABLE_COLOUR));
    let mut nearest = vec![f32::INFINITY; w * h];
    let radius = (w.min(h) as f32 / 250.0).max(1.0);
    let r = radius.ceil() as i64;
    for p in points {
        let Some((uv, depth)) = camera.project(p) else { continue };
        let shade = 0.55 + 0.45 * (p.z / 0.05).clamp(0.0, 1.0);
        let c = colour.map(|v| (f32::from(v) * shade).round().min(255.0) as u8);
        for dy in -r..=r {
            for dx in -r..=r {
                let (x, y) = (uv.x.round() as i64 + dx, uv.y.round() as i64 + dy);
                if x < 0 || y < 0 || x >= w as i64 || y >= h as i64 {
                    continue;
                }
                let k = y as usize * w + x as usize;
                if depth < nearest[k] && ((dx * dx + dy * dy) as f32) <= radius * radius {
                    nearest[k] = depth;
                    img.put_pixel(x as u32, y as u32, Rgb(c));
                }
            }
        }
    }
    img
}

/// One row of a report: observation | goal | achieved, the actions marked on the observation.
#[derive(Debug, Clone, Copy)]
pub struct ReportRow<'a> {
    /// The state the actions were taken from (left).
    pub observation: &'a ClothState,
    /// The goal (middle).
    pub goal: &'a ClothState,
    /// The state the actions reached (right).
    pub achieved: &'a ClothState,
    /// The arms to mark on the observation.
    pub actions: &'a [PickPlaceMark],
}

/// A grid of report rows, each observation | goal | achieved, rendered by `camera`.
pub fn render_report(
    camera: &PinholeCamera,
    mesh: &ClothMesh,
    rows: &[ReportRow<'_>],
) -> Result<RgbImage, VisionError> {
    let mut rendered = Vec::with_capacity(rows.len());
    for row in rows {
        let mut obs = render_rgb(camera, mesh, row.observation)?;
        draw_pick_place(&mut obs, camera, row.actions);
        let goal = render_rgb(camera, mesh, row.goal)?;
        let achieved = render_rgb(camera, mesh, row.achieved)?;
        rendered.push(vec![obs, goal, achieved]);
    }
    tile(&rendered)
}

/// Tiles images into a grid with 4-pixel white gaps; `rows[i][j]` goes to row `i`, column `j`.
/// Every image must have the size of the first.
pub fn tile(rows: &[Vec<RgbImage>]) -> Result<RgbImage, VisionError> {
    let Some(first) = rows.iter().flatten().next() else {
        return Err(VisionError::NoImages);
    };
    let (w, h) = first.dimensions();
    if let Some(bad) = rows.iter().flatten().find(|im| im.dimensions() != (w, h)) {
        return Err(VisionError::ImageSizeMismatch {
            image: (bad.width() as usize, bad.height() as usize),
            camera: (w as usize, h as usize),
        });
    }
    const GAP: u32 = 4;
    let cols = rows.iter().map(Vec::len).max().unwrap_or(0) as u32;
    let n_rows = rows.len() as u32;
    let mut out = RgbImage::from_pixel(
        cols * w + (cols - 1) * GAP,
        n_rows * h + (n_rows - 1) * GAP,
        Rgb(GAP_COLOUR),
    );
    for (i, row) in rows.iter().enumerate() {
        for (j, im) in row.iter().enumerate() {
            let (x0, y0) = (j as u32 * (w + GAP), i as u32 * (h + GAP));
            for (x, y, p) in im.enumerate_pixels() {
                out.put_pixel(x0 + x, y0 + y, *p);
            }
        }
    }
    Ok(out)
}

/// Writes `img` to `path` as PNG, atomically.
pub fn save_png(path: &Path, img: &RgbImage) -> Result<(), VisionError> {
    let mut bytes = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut bytes), ImageFormat::Png)
        .map_err(|e| VisionError::Image(e.to_string()))?;
    clothcorr_io::write_atomic(path, |file| file.write_all(&bytes))
        .map_err(|source| VisionError::Io { path: path.display().to_string(), source })
}

/// Renders each state of an episode and writes them to `path` as an animated GIF (looping,
/// `frame_ms` milliseconds per frame), atomically.
pub fn save_episode_gif(
    path: &Path,
    camera: &PinholeCamera,
    mesh: &ClothMesh,
    states: &[ClothState],
    frame_ms: u32,
) -> Result<(), VisionError> {
    let frames =
        states.iter().map(|s| render_rgb(camera, mesh, s)).collect::<Result<Vec<_>, _>>()?;
    save_gif(path, &frames, frame_ms)
}

/// Writes `frames` (all of one size) as an animated GIF, atomically.
pub fn save_gif(path: &Path, frames: &[RgbImage], frame_ms: u32) -> Result<(), VisionError> {
    let Some(first) = frames.first() else {
        return Err(VisionError::NoImages);
    };
    if let Some(bad) = frames.iter().find(|f| f.dimensions() != first.dimensions()) {
        return Err(VisionError::ImageSizeMismatch {
            image: (bad.width() as usize, bad.height() as usize),
            camera: (first.width() as usize, first.height() as usize),
        });
    }
    clothcorr_io::write_atomic(path, |file| {
        let mut enc = GifEncoder::new_with_speed(BufWriter::new(file), 10);
        enc.set_repeat(Repeat::Infinite).map_err(std::io::Error::other)?;
        for f in frames {
            let rgba: RgbaImage = image::DynamicImage::ImageRgb8(f.clone()).into_rgba8();
            enc.encode_frame(Frame::from_parts(
                rgba,
                0,
                0,
                Delay::from_numer_denom_ms(frame_ms, 1),
            ))
            .map_err(std::io::Error::other)?;
        }
        Ok(())
    })
    .map_err(|source| VisionError::Io { path: path.display().to_string(), source })
}

fn background(camera: &PinholeCamera, u: f32, v: f32) -> [u8; 3] {
    let d = camera.ray_direction(u, v);
    let eye = camera.eye();
    // The table is the plane z = 0 below the camera.
    if d.z < 0.0 && eye.z > 0.0 { TABLE_COLOUR } else { SKY_COLOUR }
}

/// Barycentric weights of `p` (on or near the triangle's plane) in triangle `t`.
fn barycentric(t: [Point3<f32>; 3], p: Point3<f32>) -> [f32; 3] {
    let (e0, e1, ep) = (t[1] - t[0], t[2] - t[0], p - t[0]);
    let (d00, d01, d11) = (e0.dot(&e0), e0.dot(&e1), e1.dot(&e1));
    let (d20, d21) = (ep.dot(&e0), ep.dot(&e1));
    let denom = d00 * d11 - d01 * d01;
    if denom.abs() < 1e-20 {
        return [1.0 / 3.0; 3];
    }
    let w1 = (d11 * d20 - d01 * d21) / denom;
    let w2 = (d00 * d21 - d01 * d20) / denom;
    [1.0 - w1 - w2, w1, w2]
}

fn draw_disc(img: &mut RgbImage, c: (f32, f32), outer: f32, inner: f32, colour: [u8; 3]) {
    let (w, h) = (img.width() as i64, img.height() as i64);
    let r = outer.ceil() as i64;
    for dy in -r..=r {
        for dx in -r..=r {
            let (x, y) = (c.0.round() as i64 + dx, c.1.round() as i64 + dy);
            let d = ((x as f32 - c.0).powi(2) + (y as f32 - c.1).powi(2)).sqrt();
            if x >= 0 && y >= 0 && x < w && y < h && d <= outer && d >= inner {
                img.put_pixel(x as u32, y as u32, Rgb(colour));
            }
        }
    }
}

fn draw_line(img: &mut RgbImage, a: (f32, f32), b: (f32, f32), colour: [u8; 3]) {
    let steps = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).clamp(1, 100_000);
    let thickness = (img.width().min(img.height()) as f32 / 200.0).max(1.0);
    for k in 0..=steps {
        let t = k as f32 / steps as f32;
        let p = (a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1));
        draw_disc(img, p, thickness, 0.0, colour);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::CameraPreset;

    #[test]
    fn top_and_underside_have_their_colours() {
        let mesh = ClothMesh::grid(10, 10, 0.02).unwrap();
        let flat = ClothState::flat(&mesh, 0.005);
        let cam = PinholeCamera::fabricflownet();
        let img = render_rgb(&cam, &mesh, &flat).unwrap();
        let centre = img.get_pixel(100, 100).0;
        // Blue dominates on top; the corner pixel is the table.
        assert!(centre[2] > centre[0] && centre[2] > centre[1], "{centre:?}");
        assert_eq!(img.get_pixel(0, 0).0, TABLE_COLOUR);
        // Turn the towel over (mirror in x): the underside faces the camera.
        let mut flipped = flat.clone();
        for p in &mut flipped.positions {
            p.x = -p.x;
        }
        let img = render_rgb(&cam, &mesh, &flipped).unwrap();
        let centre = img.get_pixel(100, 100).0;
        assert!(centre[0] > centre[2], "{centre:?}");
        // A camera looking at the horizon sees sky in the top half, table in the bottom half.
        let level = PinholeCamera::look_at(
            64,
            64,
            45.0,
            Point3::new(0.0, -1.0, 0.1),
            Point3::new(0.0, 0.0, 0.1),
            Vector3::z(),
        )
        .unwrap();
        let img = render_rgb(&level, &mesh, &flat).unwrap();
        assert_eq!(img.get_pixel(32, 2).0, SKY_COLOUR);
        assert_eq!(img.get_pixel(2, 62).0, TABLE_COLOUR);
        assert!(CameraPreset::Oblique.camera(64, 64).is_ok());
    }

    #[test]
    fn tile_checks_sizes() {
        let a = RgbImage::new(10, 8);
        let b = RgbImage::new(10, 8);
        let grid = tile(&[vec![a.clone(), b.clone()], vec![a.clone()]]).unwrap();
        assert_eq!(grid.dimensions(), (24, 20));
        assert!(tile(&[vec![a, RgbImage::new(3, 3)]]).is_err());
        assert!(matches!(tile(&[]), Err(VisionError::NoImages)));
    }
}
