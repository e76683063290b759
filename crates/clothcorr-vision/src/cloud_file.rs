//! Point clouds from files a real camera's software writes: PLY (ASCII and binary
//! little-endian, any extra vertex properties such as colour and normals), `.npy` (N, 3),
//! clothcorr's observation and state `.npz`, and depth images (16-bit PNG in millimetres or
//! `.npy` in metres) back-projected with given intrinsics.
//!
//! Every reader bounds what it allocates by the file's size and refuses NaN, empty and
//! malformed input with a [`VisionError::CloudFile`] that names the file, the problem and the
//! fix.

use std::io::{BufRead, BufReader, Read, Write};
use std::path::Path;

use clothcorr_sim::ClothMesh;
use image::{ImageBuffer, Luma};
use nalgebra::{Isometry3, Matrix3, Point3};
use ndarray::{Array2, ArrayD};
use ndarray_npy::{ReadNpyExt, ReadableElement};
use serde::Serialize;

use crate::{CloudSource, ObserveOptions, PinholeCamera, VisionError, observe};

/// The most points a cloud file may hold (2²⁴, a 4K depth image twice over).
pub const MAX_CLOUD_POINTS: usize = 1 << 24;

/// What a cloud file held.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum CloudFormat {
    /// A PLY file's vertices.
    Ply,
    /// An `.npy` (N, 3) array, metres.
    Npy,
    /// clothcorr's observation `.npz` (`clothcorr observe --npz`): its `points`, world frame.
    ObservationNpz,
    /// clothcorr's state `.npz`: rendered through the camera (observed), or its every particle
    /// (a goal: the complete cloud).
    StateNpz,
    /// A depth image, 16-bit PNG in millimetres.
    DepthPng,
    /// A depth image, `.npy` (H, W) in metres.
    DepthNpy,
}

/// A pinhole camera's intrinsics in pixels (OpenCV's `fx, fy, cx, cy`; no skew).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Intrinsics {
    /// Focal length along x, pixels.
    pub fx: f32,
    /// Focal length along y, pixels.
    pub fy: f32,
    /// Principal point x, pixels.
    pub cx: f32,
    /// Principal point y, pixels.
    pub cy: f32,
}

impl Intrinsics {
    /// The matrix `K`.
    pub fn matrix(&self) -> Matrix3<f32> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// These intrinsics, refused unless finite with positive focal lengths.
    pub fn checked(self) -> Result<Self, VisionError> {
        let all = [self.fx, self.fy, self.cx, self.cy];
        if !all.iter().all(|v| v.is_finite()) {
            return Err(VisionError::InvalidIntrinsics(format!(
                "fx, fy, cx, cy = {all:?} must be finite numbers (pixels)"
            )));
        }
        if self.fx <= 0.0 || self.fy <= 0.0 {
            return Err(VisionError::InvalidIntrinsics(format!(
                "focal lengths fx = {}, fy = {} must be positive (pixels)",
                self.fx, self.fy
            )));
        }
        Ok(self)
    }
}

/// How to read a depth image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthInput {
    /// The camera's intrinsics.
    pub intrinsics: Intrinsics,
    /// Its pose; `None`: the points stay in the camera frame.
    pub world_from_camera: Option<Isometry3<f32>>,
}

/// A cloud read from a file.
#[derive(Debug, Clone, PartialEq)]
pub struct LoadedCloud {
    /// The points, metres, in the file's frame (the camera frame for a depth image without a
    /// pose).
    pub points: Vec<Point3<f32>>,
    /// What the file was.
    pub format: CloudFormat,
    /// Whether the points are in the world frame (table at z = 0, z up) by construction.
    pub world_frame: bool,
}

fn bad(path: &Path, problem: impl Into<String>) -> VisionError {
    VisionError::CloudFile { path: path.display().to_string(), problem: problem.into() }
}

fn io_err(path: &Path, e: std::io::Error) -> VisionError {
    bad(path, format!("cannot read it ({e})"))
}

/// Reads the cloud in `path`, by its extension: `.ply`, `.npy` ((N, 3) points, or (H, W) depth
/// in metres when `depth` is given), `.npz` (an observation's `points`, or a state: observed
/// through `camera` when `observed`, else every particle), `.png` (16-bit depth in mm; needs
/// `depth`).
pub fn read_cloud(
    path: &Path,
    depth: Option<&DepthInput>,
    camera: &PinholeCamera,
    observed: bool,
) -> Result<LoadedCloud, VisionError> {
    let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    let (points, format, world_frame) = match ext.as_deref() {
        Some("ply") => (read_ply(path)?, CloudFormat::Ply, false),
        Some("npy") => match depth {
            Some(d) => (
                depth_points(path, &read_depth_npy(path)?, d)?,
                CloudFormat::DepthNpy,
                d.world_from_camera.is_some(),
            ),
            None => (read_points_npy(path)?, CloudFormat::Npy, false),
        },
        Some("png") => {
            let d = depth.ok_or_else(|| {
                bad(path, "a PNG is read as a depth image, which needs --intrinsics fx,fy,cx,cy")
            })?;
            (
                depth_points(path, &read_depth_png(path)?, d)?,
                CloudFormat::DepthPng,
                d.world_from_camera.is_some(),
            )
        }
        Some("npz") => read_npz_cloud(path, camera, observed)?,
        _ => {
            return Err(bad(
                path,
                "unknown extension; give a .ply, .npy (points (N, 3) or, with --intrinsics, depth \
                 (H, W) in metres), .npz (a clothcorr observation or state) or a 16-bit depth .png",
            ));
        }
    };
    check_cloud(path, &points)?;
    Ok(LoadedCloud { points, format, world_frame })
}

fn check_cloud(path: &Path, points: &[Point3<f32>]) -> Result<(), VisionError> {
    if points.is_empty() {
        return Err(bad(path, "it holds no points; give a cloud with the cloth in it"));
    }
    if let Some(k) = points.iter().position(|p| !p.coords.iter().all(|c| c.is_finite())) {
        return Err(bad(
            path,
            format!("point {k} is not finite; drop NaN/inf points before saving"),
        ));
    }
    Ok(())
}

/// An observation `.npz` (its `points`) or a state `.npz` (its particles, or their camera view).
fn read_npz_cloud(
    path: &Path,
    camera: &PinholeCamera,
    observed: bool,
) -> Result<(Vec<Point3<f32>>, CloudFormat, bool), VisionError> {
    let mut npz = clothcorr_io::open_npz(path).map_err(|e| bad(path, e.problem()))?;
    let names = npz.names().map_err(|e| bad(path, e.to_string()))?;
    let has = |n: &str| names.iter().any(|k| k == n || k == &format!("{n}.npy"));
    if has("positions") && has("rows") {
        let (mesh, state): (ClothMesh, _) =
            clothcorr_sim::load_state_npz(path).map_err(|e| bad(path, e.to_string()))?;
        let points = if observed {
            let options =
                ObserveOptions { source: CloudSource::Pixels, ..ObserveOptions::default() };
            observe(camera, &mesh, &state, &options)?.cloud.points
        } else {
            state.positions
        };
        return Ok((points, CloudFormat::StateNpz, true));
    }
    if has("points") {
        let a: Array2<f32> = npz
            .by_name("points")
            .or_else(|_| npz.by_name("points.npy"))
            .map_err(|e| bad(path, format!("`points` must be a float32 (N, 3) array ({e})")))?;
        return Ok((rows_to_points(path, a.view())?, CloudFormat::ObservationNpz, true));
    }
    Err(bad(
        path,
        "an .npz with neither `points` (a clothcorr observation) nor `positions`, `rows`, `cols` \
         (a clothcorr state); save an (N, 3) cloud as .npy instead",
    ))
}

fn rows_to_points(
    path: &Path,
    a: ndarray::ArrayView2<'_, f32>,
) -> Result<Vec<Point3<f32>>, VisionError> {
    if a.ncols() != 3 {
        return Err(bad(path, format!("the points have shape {:?}; expected (N, 3)", a.shape())));
    }
    Ok(a.rows().into_iter().map(|r| Point3::new(r[0], r[1], r[2])).collect())
}

fn read_npy<T: ReadableElement>(path: &Path) -> Result<ArrayD<T>, VisionError> {
    let file = clothcorr_io::open_npy(path).map_err(|e| bad(path, e.problem()))?;
    ArrayD::<T>::read_npy(BufReader::new(file)).map_err(|e| bad(path, e.to_string()))
}

/// An `.npy` of any shape in either dtype numpy users save, float32 or float64 (as f32).
pub fn read_float_npy(path: &Path) -> Result<ArrayD<f32>, VisionError> {
    match read_npy::<f32>(path) {
        Ok(a) => Ok(a),
        Err(_) => read_npy::<f64>(path).map(|a| a.mapv(|v| v as f32)).map_err(|_| {
            bad(path, "expected a float32 or float64 array (np.save of float points)")
        }),
    }
}

/// An `.npy` of (N, 3) points, float32 or float64, metres.
pub fn read_points_npy(path: &Path) -> Result<Vec<Point3<f32>>, VisionError> {
    let a = read_float_npy(path)?;
    let a = a.into_dimensionality::<ndarray::Ix2>().map_err(|_| {
        bad(path, "expected an (N, 3) array of points (or pass --intrinsics for a depth image)")
    })?;
    rows_to_points(path, a.view())
}

/// A depth image in metres, (H, W); 0, NaN or negative: no return.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthMap {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Row-major depth (camera z), metres.
    pub depth: Vec<f32>,
}

/// An `.npy` depth image (H, W), float32 or float64, metres.
pub fn read_depth_npy(path: &Path) -> Result<DepthMap, VisionError> {
    let a = read_float_npy(path)?;
    let a = a
        .into_dimensionality::<ndarray::Ix2>()
        .map_err(|_| bad(path, "a depth image is an (H, W) array in metres"))?;
    let (height, width) = a.dim();
    Ok(DepthMap { width, height, depth: a.iter().copied().collect() })
}

/// A 16-bit greyscale PNG depth image in millimetres (0: no return), as RealSense and Azure
/// Kinect tools save them.
pub fn read_depth_png(path: &Path) -> Result<DepthMap, VisionError> {
    let img = image::ImageReader::open(path)
        .map_err(|e| io_err(path, e))?
        .with_guessed_format()
        .map_err(|e| io_err(path, e))?
        .decode()
        .map_err(|e| bad(path, format!("not a readable PNG ({e})")))?;
    let image::DynamicImage::ImageLuma16(img) = img else {
        return Err(bad(
            path,
            format!(
                "a depth PNG must be 16-bit greyscale in millimetres; this one is {:?}",
                img.color()
            ),
        ));
    };
    let (width, height) = (img.width() as usize, img.height() as usize);
    let depth = img.pixels().map(|p| f32::from(p.0[0]) / 1000.0).collect();
    Ok(DepthMap { width, height, depth })
}

/// Writes `depth` (metres) as a 16-bit PNG in millimetres (rounded; ≤ 65.535 m), atomically.
pub fn write_depth_png(path: &Path, depth: &DepthMap) -> Result<(), VisionError> {
    let mm: Vec<u16> = depth
        .depth
        .iter()
        .map(|&d| if d > 0.0 { (d * 1e3).round().min(65535.0) as u16 } else { 0 })
        .collect();
    let img: ImageBuffer<Luma<u16>, Vec<u16>> =
        ImageBuffer::from_raw(depth.width as u32, depth.height as u32, mm)
            .ok_or_else(|| VisionError::Image("depth size does not match its data".into()))?;
    let mut bytes = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png)
        .map_err(|e| VisionError::Image(e.to_string()))?;
    clothcorr_io::write_atomic(path, |f| f.write_all(&bytes))
        .map_err(|source| VisionError::Io { path: path.display().to_string(), source })
}

/// Back-projects every pixel with a positive finite depth (row-major order), in the world frame
/// when a pose is given, else in the camera frame.
pub fn depth_points(
    path: &Path,
    depth: &DepthMap,
    input: &DepthInput,
) -> Result<Vec<Point3<f32>>, VisionError> {
    let k = input.intrinsics.checked()?.matrix();
    let pose = input.world_from_camera.unwrap_or_else(Isometry3::identity);
    if depth.width == 0 || depth.height == 0 || depth.depth.len() != depth.width * depth.height {
        return Err(bad(path, "the depth image is empty"));
    }
    // The camera only serves its back-projection; a file's size beyond the preset sides is fine.
    let camera = PinholeCamera::from_matrices(
        depth.width.min(crate::camera::MAX_IMAGE_SIDE),
        depth.height.min(crate::camera::MAX_IMAGE_SIDE),
        k,
        pose.to_homogeneous(),
    )
    .map_err(|e| bad(path, e.to_string()))?;
    Ok(depth
        .depth
        .iter()
        .enumerate()
        .filter(|(_, d)| d.is_finite() && **d > 0.0)
        .map(|(px, &d)| {
            camera.back_project((px % depth.width) as f32, (px / depth.width) as f32, d)
        })
        .collect())
}

/// The PLY scalar types.
#[derive(Debug, Clone, Copy, PartialEq)]
enum PlyType {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl PlyType {
    fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    fn read_le(self, b: &[u8]) -> f64 {
        match self {
            Self::I8 => f64::from(b[0] as i8),
            Self::U8 => f64::from(b[0]),
            Self::I16 => f64::from(i16::from_le_bytes([b[0], b[1]])),
            Self::U16 => f64::from(u16::from_le_bytes([b[0], b[1]])),
            Self::I32 => f64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Self::U32 => f64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Self::F32 => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Self::F64 => f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]),
        }
    }
}

#[derive(Debug, Clone)]
enum PlyProperty {
    Scalar { name: String, kind: PlyType },
    List { count: PlyType, item: PlyType },
}

#[derive(Debug, Clone)]
struct PlyElement {
    name: String,
    count: usize,
    properties: Vec<PlyProperty>,
}

/// The vertices (`x`, `y`, `z`) of a PLY file, ASCII or binary little-endian; other vertex
/// properties (colour, normals, …) and other elements (faces) are read past.
pub fn read_ply(path: &Path) -> Result<Vec<Point3<f32>>, VisionError> {
    let file = std::fs::File::open(path).map_err(|e| io_err(path, e))?;
    let file_len = file.metadata().map_err(|e| io_err(path, e))?.len();
    let mut r = BufReader::new(file);
    let mut line = String::new();
    let read_line =
        |r: &mut BufReader<std::fs::File>, line: &mut String| -> Result<(), VisionError> {
            line.clear();
            // A header line longer than this is not a PLY header.
            let n = r.by_ref().take(4096).read_line(line).map_err(|e| io_err(path, e))?;
            if n == 0 {
                return Err(bad(path, "the PLY header ends before `end_header`"));
            }
            Ok(())
        };
    read_line(&mut r, &mut line)?;
    if line.trim_end() != "ply" {
        return Err(bad(path, "not a PLY file (it must start with a `ply` line)"));
    }
    let mut binary = None;
    let mut elements: Vec<PlyElement> = Vec::new();
    for _ in 0..10_000 {
        read_line(&mut r, &mut line)?;
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["format", "ascii", _] => binary = Some(false),
            ["format", "binary_little_endian", _] => binary = Some(true),
            ["format", "binary_big_endian", _] => {
                return Err(bad(
                    path,
                    "binary big-endian PLY is not read; save as ASCII or binary little-endian",
                ));
            }
            ["format", ..] => {
                return Err(bad(path, format!("unknown PLY format line {:?}", line.trim())));
            }
            ["comment", ..] | ["obj_info", ..] | [] => {}
            ["element", name, count] => {
                let count: usize = count
                    .parse()
                    .map_err(|_| bad(path, format!("element {name} has count {count:?}")))?;
                elements.push(PlyElement {
                    name: (*name).to_owned(),
                    count,
                    properties: Vec::new(),
                });
            }
            ["property", "list", count, item, _name] => {
                let (Some(count), Some(item)) = (PlyType::parse(count), PlyType::parse(item))
                else {
                    return Err(bad(path, format!("unknown PLY list types in {:?}", line.trim())));
                };
                let e = elements
                    .last_mut()
                    .ok_or_else(|| bad(path, "a property before any element"))?;
                e.properties.push(PlyProperty::List { count, item });
            }
            ["property", kind, name] => {
                let kind = PlyType::parse(kind)
                    .ok_or_else(|| bad(path, format!("unknown PLY property type {kind:?}")))?;
                let e = elements
                    .last_mut()
                    .ok_or_else(|| bad(path, "a property before any element"))?;
                e.properties.push(PlyProperty::Scalar { name: (*name).to_owned(), kind });
            }
            ["end_header"] => {
                let binary =
                    binary.ok_or_else(|| bad(path, "the PLY header has no `format` line"))?;
                return read_ply_body(path, &mut r, &elements, binary, file_len);
            }
            _ => return Err(bad(path, format!("unexpected PLY header line {:?}", line.trim()))),
        }
    }
    Err(bad(path, "the PLY header has no `end_header` in its first 10 000 lines"))
}

fn read_ply_body(
    path: &Path,
    r: &mut BufReader<std::fs::File>,
    elements: &[PlyElement],
    binary: bool,
    file_len: u64,
) -> Result<Vec<Point3<f32>>, VisionError> {
    let vertex = elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| bad(path, "the PLY file has no `vertex` element"))?;
    let v = &elements[vertex];
    if v.count == 0 {
        return Err(bad(path, "the PLY file has no vertices; give a cloud with the cloth in it"));
    }
    if v.count > MAX_CLOUD_POINTS {
        return Err(bad(path, format!("{} vertices (at most {MAX_CLOUD_POINTS})", v.count)));
    }
    let axis = |a: &str| {
        v.properties.iter().position(|p| matches!(p, PlyProperty::Scalar { name, .. } if name == a))
    };
    let (Some(ix), Some(iy), Some(iz)) = (axis("x"), axis("y"), axis("z")) else {
        return Err(bad(path, "the vertices have no x, y and z properties"));
    };
    // Each element is at least a byte per property (binary) or two (ASCII), so a count beyond
    // what the file can hold is refused before anything is allocated.
    let min_bytes: u64 =
        elements.iter().map(|e| e.count as u64 * e.properties.len().max(1) as u64).sum();
    if min_bytes > file_len {
        return Err(bad(
            path,
            "the PLY header declares more data than the file holds (truncated?)",
        ));
    }
    let mut points = Vec::with_capacity(v.count);
    let mut words = AsciiWords::default();
    for (k, e) in elements.iter().enumerate().take(vertex + 1) {
        for i in 0..e.count {
            let mut values = [0.0f64; 3];
            for (j, p) in e.properties.iter().enumerate() {
                let value = if binary {
                    read_binary_property(path, r, p)?
                } else {
                    read_ascii_property(path, r, &mut words, p)?
                };
                if k == vertex {
                    for (slot, idx) in [ix, iy, iz].into_iter().enumerate() {
                        if j == idx {
                            values[slot] = value;
                        }
                    }
                }
            }
            if k == vertex {
                let p = Point3::new(values[0] as f32, values[1] as f32, values[2] as f32);
                if !p.coords.iter().all(|c| c.is_finite()) {
                    return Err(bad(
                        path,
                        format!("vertex {i} is not finite; drop NaN/inf points"),
                    ));
                }
                points.push(p);
            }
        }
    }
    Ok(points)
}

/// Reads one property's value (a list's values are read past; its count is returned).
fn read_binary_property(
    path: &Path,
    r: &mut impl Read,
    p: &PlyProperty,
) -> Result<f64, VisionError> {
    let mut buf = [0u8; 8];
    let mut scalar = |r: &mut dyn Read, kind: PlyType| -> Result<f64, VisionError> {
        r.read_exact(&mut buf[..kind.size()])
            .map_err(|_| bad(path, "the PLY data ends before its header says (truncated?)"))?;
        Ok(kind.read_le(&buf))
    };
    match p {
        PlyProperty::Scalar { kind, .. } => scalar(r, *kind),
        PlyProperty::List { count, item } => {
            let n = scalar(r, *count)?;
            if !(0.0..=1e6).contains(&n) {
                return Err(bad(path, format!("a PLY list of {n} items")));
            }
            for _ in 0..n as usize {
                scalar(r, *item)?;
            }
            Ok(n)
        }
    }
}

/// The whitespace-separated words of an ASCII PLY body, a line at a time.
#[derive(Default)]
struct AsciiWords {
    line: String,
    pos: usize,
}

impl AsciiWords {
    fn next(&mut self, path: &Path, r: &mut impl BufRead) -> Result<f64, VisionError> {
        loop {
            let rest = &self.line[self.pos..];
            let trimmed = rest.trim_start();
            if !trimmed.is_empty() {
                let start = self.line.len() - trimmed.len();
                let end = trimmed.find(char::is_whitespace).map_or(self.line.len(), |e| start + e);
                let word = &self.line[start..end];
                self.pos = end;
                return word
                    .parse::<f64>()
                    .map_err(|_| bad(path, format!("{word:?} in the PLY data is not a number")));
            }
            self.line.clear();
            self.pos = 0;
            let n =
                r.by_ref().take(1 << 16).read_line(&mut self.line).map_err(|e| io_err(path, e))?;
            if n == 0 {
                return Err(bad(path, "the PLY data ends before its header says (truncated?)"));
            }
        }
    }
}

fn read_ascii_property(
    path: &Path,
    r: &mut impl BufRead,
    words: &mut AsciiWords,
    p: &PlyProperty,
) -> Result<f64, VisionError> {
    match p {
        PlyProperty::Scalar { .. } => words.next(path, r),
        PlyProperty::List { .. } => {
            let n = words.next(path, r)?;
            if !(0.0..=1e6).contains(&n) || n.fract() != 0.0 {
                return Err(bad(path, format!("a PLY list of {n} items")));
            }
            for _ in 0..n as usize {
                words.next(path, r)?;
            }
            Ok(n)
        }
    }
}

/// How [`write_ply`] encodes the vertices.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlyEncoding {
    /// Text, one vertex per line (shortest round-trip decimals: exact).
    Ascii,
    /// Binary little-endian float32.
    BinaryLittleEndian,
}

/// Writes `points` as a PLY file of float vertices (and, if given, a uchar colour per vertex),
/// atomically.
pub fn write_ply(
    path: &Path,
    points: &[Point3<f32>],
    colours: Option<&[[u8; 3]]>,
    encoding: PlyEncoding,
) -> Result<(), VisionError> {
    if colours.is_some_and(|c| c.len() != points.len()) {
        return Err(VisionError::MaskLength {
            expected: points.len(),
            got: colours.map_or(0, <[_]>::len),
        });
    }
    let format = match encoding {
        PlyEncoding::Ascii => "ascii",
        PlyEncoding::BinaryLittleEndian => "binary_little_endian",
    };
    let mut out = format!(
        "ply\nformat {format} 1.0\ncomment clothcorr\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\n",
        points.len()
    );
    if colours.is_some() {
        out.push_str("property uchar red\nproperty uchar green\nproperty uchar blue\n");
    }
    out.push_str("end_header\n");
    let mut bytes = out.into_bytes();
    for (k, p) in points.iter().enumerate() {
        let c = colours.map(|c| c[k]);
        match encoding {
            PlyEncoding::Ascii => {
                let mut line = format!("{} {} {}", p.x, p.y, p.z);
                if let Some([r, g, b]) = c {
                    line.push_str(&format!(" {r} {g} {b}"));
                }
                line.push('\n');
                bytes.extend_from_slice(line.as_bytes());
            }
            PlyEncoding::BinaryLittleEndian => {
                for v in [p.x, p.y, p.z] {
                    bytes.extend_from_slice(&v.to_le_bytes());
                }
                if let Some(c) = c {
                    bytes.extend_from_slice(&c);
                }
            }
        }
    }
    clothcorr_io::write_atomic(path, |f| f.write_all(&bytes))
        .map_err(|source| VisionError::Io { path: path.display().to_string(), source })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud() -> Vec<Point3<f32>> {
        (0..50)
            .map(|k| {
                Point3::new(k as f32 * 0.013 - 0.2, (k * k) as f32 * 1e-4, 0.0061 + k as f32 * 1e-5)
            })
            .collect()
    }

    #[test]
    fn ply_round_trips_exactly_in_both_encodings() {
        let dir = tempfile::tempdir().unwrap();
        let points = cloud();
        let colours: Vec<[u8; 3]> = (0..50).map(|k| [k as u8, 2, 3]).collect();
        for (enc, c) in [
            (PlyEncoding::Ascii, None),
            (PlyEncoding::BinaryLittleEndian, None),
            (PlyEncoding::Ascii, Some(colours.as_slice())),
            (PlyEncoding::BinaryLittleEndian, Some(colours.as_slice())),
        ] {
            let path = dir.path().join("c.ply");
            write_ply(&path, &points, c, enc).unwrap();
            assert_eq!(read_ply(&path).unwrap(), points, "{enc:?}");
        }
    }

    #[test]
    fn ply_with_normals_and_faces_reads_its_vertices() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("mesh.ply");
        let text = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float nx\nproperty double x\nproperty double y\nproperty double z\nproperty uchar red\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 1 2 3 255\n0 4 5 6 0\n1 7 8 9 9\n3 0 1 2\n";
        std::fs::write(&path, text).unwrap();
        let p = read_ply(&path).unwrap();
        assert_eq!(
            p,
            vec![
                Point3::new(1.0, 2.0, 3.0),
                Point3::new(4.0, 5.0, 6.0),
                Point3::new(7.0, 8.0, 9.0)
            ]
        );
    }

    #[test]
    fn bad_ply_files_are_named_errors() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.ply");
        for (text, says) in [
            (
                "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nend_header\n",
                "no vertices",
            ),
            (
                "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n",
                "truncated",
            ),
            (
                "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 nan 3\n",
                "not finite",
            ),
            ("ply\nformat binary_big_endian 1.0\nend_header\n", "big-endian"),
            (
                "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n",
                "no x, y and z",
            ),
            ("PLY?\n", "not a PLY"),
            (
                "ply\nformat ascii 1.0\nelement vertex 100000000000\nproperty float x\nproperty float y\nproperty float z\nend_header\n",
                "vertices (at most",
            ),
            ("ply\nformat ascii 1.0\n", "ends before `end_header`"),
        ] {
            std::fs::write(&path, text).unwrap();
            let e = read_ply(&path).unwrap_err().to_string();
            assert!(e.contains(says), "{text:?}: {e}");
        }
    }

    #[test]
    fn depth_png_and_npy_back_project_like_the_camera() {
        let dir = tempfile::tempdir().unwrap();
        let intrinsics = Intrinsics { fx: 100.0, fy: 100.0, cx: 1.5, cy: 1.0 };
        let depth = DepthMap {
            width: 4,
            height: 3,
            depth: vec![0.0, 0.5, 0.65, 0.65, 0.0, 0.0, 0.7, 0.651, 0.0, 0.0, 0.0, 1.0],
        };
        let png = dir.path().join("d.png");
        write_depth_png(&png, &depth).unwrap();
        let read = read_depth_png(&png).unwrap();
        assert_eq!(read, depth);
        let input = DepthInput { intrinsics, world_from_camera: None };
        let points = depth_points(&png, &read, &input).unwrap();
        assert_eq!(points.len(), 6);
        // Pixel (1, 0) at 0.5 m: x = (1 - 1.5)/100 · 0.5, y = (0 - 1)/100 · 0.5.
        assert!((points[0] - Point3::new(-0.0025, -0.005, 0.5)).norm() < 1e-7);
        let bad = DepthInput {
            intrinsics: Intrinsics { fx: f32::NAN, ..intrinsics },
            world_from_camera: None,
        };
        assert!(depth_points(&png, &read, &bad).unwrap_err().to_string().contains("finite"));
        let npy = dir.path().join("d.npy");
        ndarray_npy::write_npy(&npy, &Array2::from_shape_vec((3, 4), depth.depth.clone()).unwrap())
            .unwrap();
        assert_eq!(read_depth_npy(&npy).unwrap(), depth);
    }

    #[test]
    fn npy_points_in_float64_are_read() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.npy");
        let a = Array2::from_shape_fn((5, 3), |(i, j)| (i * 3 + j) as f64 * 0.1);
        ndarray_npy::write_npy(&path, &a).unwrap();
        let p = read_points_npy(&path).unwrap();
        assert_eq!(p.len(), 5);
        assert!((p[4].z - 1.4).abs() < 1e-6);
        let wrong = Array2::<f32>::zeros((5, 2));
        ndarray_npy::write_npy(&path, &wrong).unwrap();
        assert!(read_points_npy(&path).unwrap_err().to_string().contains("(N, 3)"));
    }
}
