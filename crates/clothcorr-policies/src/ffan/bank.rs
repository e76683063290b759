//! Picks retrieved from the nearest training examples (`ffan:picks=bank`, beyond the thesis).
//!
//! 3DPickNet1/2 must learn, from one flow vector per particle, which particle a fold was made with;
//! on estimated flow they plateau near 7 mm on `fold-val` while the goal's own picks, placed by the
//! same flow, reach 4.7 (docs/findings.md, "The pick bank"). A training set of 8192 folds (and its
//! copies under the towel's symmetries) covers the space of single folds densely, so this selector
//! looks the answer up instead: it compares the observation and the estimated goal (observation +
//! flow) with every example's observation and goal on a coarse grid of particles, takes the `k`
//! nearest, and uses the pick particles most of them agree on. The places are the examples'
//! places, averaged (`bank-place=examples`, the default), or pick + flow as for the nets
//! (`bank-place=flow`). It is a retrieval method over the same data the nets train on, with no
//! test data in it (the suites use other seeds), so it does well where the test goals resemble
//! the training folds (docs/results.md).
//!
//! The bank is a `.npz` (`clothcorr train pickbank`, [`PickBank::save`]): `rows`, `cols` (the
//! towel), `points` (`[m]` int32, the particles the descriptors sample, closed under the grid's
//! symmetries), `starts` and `goals` (`[n, m, 3]` f32, metres, each example moved so that its
//! observation's xy centroid over `points` is the origin), `picks` (`[n, 2]` int32, −1 for no
//! second arm), `places` (`[n, 2, 3]` f32, metres, in the same frame). The symmetric copies are
//! made when it is loaded ([docs/formats.md](../../../../docs/formats.md)).

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::SystemTime;

use clothcorr_sim::{Arm, ClothMesh, PickPlace};
use clothcorr_tasks::TaskError;

use crate::PolicyError;
use nalgebra::{Point3, Vector3};
use ndarray::{Array1, Array2, Array3};
use rayon::prelude::*;

use super::symmetry::{Symmetries, symmetries_of, xy_centre};
use super::{PickSelector, action_from_picks};

/// A cloud sampled at [`PickBank::points`], centred: one xyz per point, m.
pub type Descriptor = Vec<[f32; 3]>;

/// One example as the bank keeps it: observation and goal descriptors (`points.len()` xyz
/// each, centred) and the picked particles.
#[derive(Debug, Clone, PartialEq)]
pub struct BankExample {
    /// The observation's descriptor.
    pub start: Descriptor,
    /// The goal's descriptor, centred on the observation's centroid.
    pub goal: Descriptor,
    /// The first arm's particle, and the second's when there is one (−1 when there is not).
    pub picks: [i32; 2],
    /// Where each arm placed, m, centred as the descriptors are (zeros for no second arm).
    pub places: [[f32; 3]; 2],
}

/// Training examples keyed by coarse descriptors of (observation, goal) (module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct PickBank {
    /// The towel's particle rows.
    pub rows: usize,
    /// The towel's particle columns.
    pub cols: usize,
    /// The particles the descriptors sample.
    pub points: Vec<u32>,
    /// The examples as stored (their copies under the towel's symmetries are made when a
    /// selector is built over the bank).
    pub examples: Vec<BankExample>,
}

/// `m` indices spread evenly over `0..n` (both ends kept), closed under `i → n − 1 − i` so that
/// the grid's mirrors map the sampled particles onto sampled particles.
pub fn even_indices(n: usize, m: usize) -> Vec<usize> {
    let m = m.clamp(1, n.max(1));
    let mut out: Vec<usize> = (0..m)
        .map(|k| if m == 1 { 0 } else { (k * (n - 1) + (m - 1) / 2) / (m - 1) })
        .flat_map(|i| [i, n - 1 - i])
        .collect();
    out.sort_unstable();
    out.dedup();
    out
}

fn bank_err(path: &Path, problem: String) -> TaskError {
    // The bank is made by a command, not regenerated on the fly: the fix names that command.
    let problem = format!(
        "{problem}; rebuild it with `clothcorr train pickbank --data DATA --out FOLDER` \
         (it writes FOLDER/pick_bank.npz)"
    );
    TaskError::Malformed { path: path.to_owned(), problem }
}

impl PickBank {
    /// The descriptor particles of a `rows × cols` towel sampled on about `grid × grid` points.
    pub fn descriptor_points(rows: usize, cols: usize, grid: usize) -> Vec<u32> {
        let (ri, ci) = (even_indices(rows, grid), even_indices(cols, grid));
        ri.iter().flat_map(|&i| ci.iter().map(move |&j| (i * cols + j) as u32)).collect()
    }

    /// An empty bank for `mesh`, its descriptors on about `grid × grid` particles.
    pub fn new(mesh: &ClothMesh, grid: usize) -> Self {
        Self {
            rows: mesh.rows,
            cols: mesh.cols,
            points: Self::descriptor_points(mesh.rows, mesh.cols, grid),
            examples: Vec::new(),
        }
    }

    /// The descriptors of an (observation, goal) pair of full clouds: both sampled at
    /// [`PickBank::points`] and moved so that the sampled observation's xy centroid is the origin.
    pub fn describe(
        &self,
        start: &[Point3<f32>],
        goal: &[Point3<f32>],
    ) -> Result<(Descriptor, Descriptor), TaskError> {
        let n = self.rows * self.cols;
        for (what, cloud) in [("pick bank observation", start), ("pick bank goal", goal)] {
            if cloud.len() != n {
                return Err(TaskError::ParticleCountMismatch {
                    what,
                    expected: n,
                    got: cloud.len(),
                });
            }
            if let Some(index) = cloud.iter().position(|p| !p.coords.iter().all(|v| v.is_finite()))
            {
                return Err(TaskError::NotFinite { what, index });
            }
        }
        let (cx, cy) = self.centre(start);
        let take = |cloud: &[Point3<f32>]| {
            self.points
                .iter()
                .map(|&k| {
                    let p = cloud[k as usize];
                    [p.x - cx, p.y - cy, p.z]
                })
                .collect::<Vec<_>>()
        };
        Ok((take(start), take(goal)))
    }

    /// The xy centroid of `start`'s descriptor particles: the origin of the descriptors.
    pub fn centre(&self, start: &[Point3<f32>]) -> (f32, f32) {
        let m = self.points.len().max(1) as f32;
        let (x, y) = self.points.iter().fold((0.0, 0.0), |(x, y), &k| {
            let p = start.get(k as usize).copied().unwrap_or_else(Point3::origin);
            (x + p.x, y + p.y)
        });
        (x / m, y / m)
    }

    /// Adds the example (observation, goal, picked particles and where they were placed).
    pub fn push(
        &mut self,
        start: &[Point3<f32>],
        goal: &[Point3<f32>],
        picks: &[usize],
        places: &[[f32; 3]],
    ) -> Result<(), TaskError> {
        let n = self.rows * self.cols;
        let bad = |problem: String| PolicyError::BankExample { problem }.at("pick bank");
        if picks.is_empty() || picks.len() > 2 || picks.iter().any(|&k| k >= n) {
            return Err(bad(format!("picks {picks:?}: pass one or two particles below {n}")));
        }
        if places.len() != picks.len() || places.iter().flatten().any(|v| !v.is_finite()) {
            return Err(bad(format!("places {places:?}: pass one finite place per pick")));
        }
        let (cx, cy) = self.centre(start);
        let (start, goal) = self.describe(start, goal)?;
        let mut centred = [[0.0; 3]; 2];
        for (c, p) in centred.iter_mut().zip(places) {
            *c = [p[0] - cx, p[1] - cy, p[2]];
        }
        let picks = [picks[0] as i32, picks.get(1).map_or(-1, |&k| k as i32)];
        self.examples.push(BankExample { start, goal, picks, places: centred });
        Ok(())
    }

    /// Writes the bank as `.npz` (module docs), atomically.
    pub fn save(&self, path: &Path) -> Result<(), TaskError> {
        let (n, m) = (self.examples.len(), self.points.len());
        let flat = |f: fn(&BankExample) -> &Vec<[f32; 3]>| {
            let v: Vec<f32> =
                self.examples.iter().flat_map(|e| f(e).iter().flatten()).copied().collect();
            Array3::from_shape_vec((n, m, 3), v)
        };
        let shape = |e: ndarray::ShapeError| bank_err(path, e.to_string());
        let starts = flat(|e| &e.start).map_err(shape)?;
        let goals = flat(|e| &e.goal).map_err(shape)?;
        let picks = Array2::from_shape_vec(
            (n, 2),
            self.examples.iter().flat_map(|e| e.picks).collect::<Vec<i32>>(),
        )
        .map_err(shape)?;
        let places = Array3::from_shape_vec(
            (n, 2, 3),
            self.examples.iter().flat_map(|e| e.places.into_iter().flatten()).collect::<Vec<f32>>(),
        )
        .map_err(shape)?;
        let points = Array1::from_vec(self.points.iter().map(|&k| k as i32).collect());
        clothcorr_io::write_npz_atomic(path, |npz| {
            npz.add("rows", &ndarray::arr0(self.rows as i32))?;
            npz.add("cols", &ndarray::arr0(self.cols as i32))?;
            npz.add("points", &points)?;
            npz.add("starts", &starts)?;
            npz.add("goals", &goals)?;
            npz.add("picks", &picks)?;
            npz.add("places", &places)
        })
        .map_err(|source| TaskError::Io {
            action: "write",
            path: path.to_owned(),
            source,
        })
    }

    /// Reads a bank [`PickBank::save`] wrote; every shape, index and value is checked.
    pub fn load(path: &Path) -> Result<Self, TaskError> {
        let bad = |problem: String| bank_err(path, problem);
        let mut npz = clothcorr_io::open_npz(path).map_err(|e| match e {
            // A missing bank names the command that builds it.
            clothcorr_io::NpzError::Io { source, .. } => TaskError::Io {
                action: "open the pick bank (build it with `clothcorr train pickbank`)",
                path: path.to_owned(),
                source,
            },
            other => bad(other.problem()),
        })?;
        let scalar = |npz: &mut ndarray_npy::NpzReader<std::fs::File>, key: &str| {
            npz.by_name::<ndarray::OwnedRepr<i32>, ndarray::Ix0>(key)
                .map_err(|e| bad(format!("{key}: {e}")))
                .and_then(|a| {
                    usize::try_from(a.into_scalar())
                        .ok()
                        .filter(|&v| v > 0)
                        .ok_or_else(|| bad(format!("{key} must be positive")))
                })
        };
        let rows = scalar(&mut npz, "rows")?;
        let cols = scalar(&mut npz, "cols")?;
        let points: Array1<i32> = npz.by_name("points").map_err(|e| bad(format!("points: {e}")))?;
        let starts: Array3<f32> = npz.by_name("starts").map_err(|e| bad(format!("starts: {e}")))?;
        let goals: Array3<f32> = npz.by_name("goals").map_err(|e| bad(format!("goals: {e}")))?;
        let picks: Array2<i32> = npz.by_name("picks").map_err(|e| bad(format!("picks: {e}")))?;
        let places: Array3<f32> = npz.by_name("places").map_err(|e| bad(format!("places: {e}")))?;
        let (n, m) = (picks.nrows(), points.len());
        // A towel of more than a million particles is no towel this simulator makes: refuse it
        // before laying out its symmetries.
        let particles = rows
            .checked_mul(cols)
            .filter(|&n| n <= 1 << 20)
            .ok_or_else(|| bad(format!("a {rows}×{cols} towel is too large for a pick bank")))?;
        if starts.dim() != (n, m, 3)
            || goals.dim() != (n, m, 3)
            || picks.ncols() != 2
            || places.dim() != (n, 2, 3)
            || n == 0
        {
            return Err(bad(format!(
                "shapes starts {:?}, goals {:?}, picks {:?}, places {:?} do not fit {m} points; expected [n, {m}, 3] twice, [n, 2] and [n, 2, 3] with n > 0",
                starts.shape(),
                goals.shape(),
                picks.shape(),
                places.shape()
            )));
        }
        let points: Vec<u32> = points
            .iter()
            .map(|&k| u32::try_from(k).ok().filter(|&k| (k as usize) < particles))
            .collect::<Option<_>>()
            .ok_or_else(|| bad(format!("a point index is outside 0..{particles}")))?;
        if starts.iter().chain(goals.iter()).chain(places.iter()).any(|v| !v.is_finite()) {
            return Err(bad("a descriptor holds a non-finite coordinate".into()));
        }
        let mut examples = Vec::with_capacity(n);
        for s in 0..n {
            let p = [picks[[s, 0]], picks[[s, 1]]];
            let ok = |k: i32| k >= 0 && (k as usize) < particles;
            if !ok(p[0]) || !(p[1] == -1 || ok(p[1])) {
                return Err(bad(format!("example {s}: picks {p:?} are outside 0..{particles}")));
            }
            let row = |a: &Array3<f32>| {
                (0..m).map(|j| [a[[s, j, 0]], a[[s, j, 1]], a[[s, j, 2]]]).collect()
            };
            let place = |arm: usize| [0, 1, 2].map(|a| places[[s, arm, a]]);
            examples.push(BankExample {
                start: row(&starts),
                goal: row(&goals),
                picks: p,
                places: [place(0), place(1)],
            });
        }
        Ok(Self { rows, cols, points, examples })
    }
}

/// Which file a loaded bank came from, and as it was then (a rewritten file is loaded again).
#[derive(Debug, Clone, PartialEq, Eq)]
struct BankFile {
    path: PathBuf,
    len: u64,
    modified: Option<SystemTime>,
}

/// A bank as loaded, with its search layout.
struct LoadedBank {
    bank: PickBank,
    search: SearchBank,
}

impl LoadedBank {
    fn new(bank: PickBank) -> Result<Self, TaskError> {
        // The symmetries depend on the grid alone, not on the spacing.
        let mesh = ClothMesh::grid(bank.rows, bank.cols, 0.01)?;
        let search = SearchBank::new(&bank, &mesh)?;
        Ok(Self { bank, search })
    }
}

/// A bank ready to search: every example and its copies under the towel's symmetries, the
/// descriptors in one contiguous block.
struct SearchBank {
    /// `[examples × copies][2 m × 3]`: the observation's descriptor, then the goal's.
    descriptors: Vec<f32>,
    picks: Vec<[i32; 2]>,
    places: Vec<[[f32; 3]; 2]>,
    width: usize,
    /// Per copy, [`shape_histogram`] of its goal: a turn-invariant prefilter for `bank-turn`.
    histograms: Vec<[f32; 2 * RADIAL_BINS]>,
}

impl SearchBank {
    fn new(bank: &PickBank, mesh: &ClothMesh) -> Result<Self, TaskError> {
        let slot_of: std::collections::HashMap<u32, usize> =
            bank.points.iter().enumerate().map(|(a, &k)| (k, a)).collect();
        let m = bank.points.len();
        let mut descriptors = Vec::new();
        let mut picks = Vec::new();
        let mut places = Vec::new();
        for s in symmetries_of(mesh, Symmetries::Grid) {
            // Copy slot a holds the original's particle perm[points[a]], turned by `linear`.
            let from: Vec<usize> = bank
                .points
                .iter()
                .map(|&k| slot_of.get(&s.perm[k as usize]).copied())
                .collect::<Option<_>>()
                .ok_or_else(|| PolicyError::BankSymmetry.at("ffan:picks=bank"))?;
            let mut inverse = vec![0u32; s.perm.len()];
            for (k, &p) in s.perm.iter().enumerate() {
                inverse[p as usize] = k as u32;
            }
            let turn = |v: &[f32; 3]| {
                let xy = s.linear * nalgebra::Vector2::new(v[0], v[1]);
                [xy.x, xy.y, v[2]]
            };
            for e in &bank.examples {
                for cloud in [&e.start, &e.goal] {
                    descriptors.extend(from.iter().flat_map(|&a| turn(&cloud[a])));
                }
                let map = |k: i32| if k < 0 { -1 } else { inverse[k as usize] as i32 };
                picks.push([map(e.picks[0]), map(e.picks[1])]);
                places.push(e.places.map(|p| turn(&p)));
            }
        }
        let mut search =
            Self { descriptors, picks, places, width: 2 * m * 3, histograms: Vec::new() };
        search.histograms =
            (0..search.picks.len()).map(|i| shape_histogram(&search.goal_points(i))).collect();
        Ok(search)
    }

    /// Points per descriptor.
    fn points(&self) -> usize {
        self.width / 6
    }

    /// Copy `i`'s observation descriptor, xyz flattened.
    fn start_of(&self, i: usize) -> &[f32] {
        &self.descriptors[i * self.width..][..self.width / 2]
    }

    /// Copy `i`'s goal descriptor as points.
    fn goal_points(&self, i: usize) -> Vec<Point3<f32>> {
        self.descriptors[i * self.width + self.width / 2..][..self.width / 2]
            .chunks_exact(3)
            .map(|c| Point3::new(c[0], c[1], c[2]))
            .collect()
    }

    /// The `k` copies nearest the query (mean point distance over the observation's and the
    /// goal's descriptors, summed), nearest first: (index, distance in m).
    fn nearest(&self, query: &[f32], k: usize) -> Vec<(usize, f32)> {
        let points = self.points().max(1) as f32;
        let mut d: Vec<(usize, f32)> = self
            .descriptors
            .par_chunks_exact(self.width)
            .enumerate()
            .map(|(i, e)| (i, point_distance_sum(e, query) / points))
            .collect();
        let k = k.clamp(1, d.len());
        d.select_nth_unstable_by(k - 1, |a, b| a.1.total_cmp(&b.1));
        d.truncate(k);
        d.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        d
    }
}

/// A [`PickSelector`] that takes its picks from the [`PickBank`] examples nearest the
/// (observation, observation + flow) pair (module docs).
pub struct BankPicks {
    shared: Arc<LoadedBank>,
    /// Examples consulted per decision.
    pub neighbours: usize,
    /// Two examples agree on a pick when their particles lie within this many grid steps
    /// (in rows and in columns).
    pub agree_steps: usize,
    /// One arm when the second's flow is shorter than this, m.
    pub min_flow: f32,
    /// Weight of the goal-shape term: the examples nearest by descriptor (a shortlist of
    /// [`BankPicks::shortlist`]) are re-ranked by descriptor distance plus this times the mean
    /// distance from each example's goal points to the goal cloud itself. The goal cloud is
    /// exact where the estimated flow is not (its error is largest on the flap), but it says
    /// nothing of which particle lies where, so it refines the descriptor and does not replace
    /// it. 0: descriptors alone.
    pub shape_weight: f32,
    /// How many examples the goal-shape term re-ranks.
    pub shortlist: usize,
    /// Place where the agreeing examples placed (their mean), not at pick + flow.
    pub place_from_examples: bool,
    /// Judge an example's goal shape after moving it rigidly (in the table's plane) onto the
    /// goal cloud, so that a goal RANSAC left slightly turned still finds its fold (`bank-fit=rigid`).
    pub rigid_shape: bool,
    /// Search turns of each example about its goal's centroid (`bank-turn=on`, the whole
    /// circle, refined to 1°): the shape decides the fold and the turn, and the flow
    /// descriptor which of the towel's symmetric labellings (`turned_nearest`). The examples
    /// are shortlisted by a turn-invariant histogram instead of the flow descriptor. For goals
    /// turned by more than RANSAC recovers.
    pub turn_search: bool,
}

impl BankPicks {
    /// The pick bank file in the models folder.
    pub fn path(dir: &Path) -> std::path::PathBuf {
        dir.join("pick_bank.npz")
    }

    /// A selector over `bank` with the settings chosen on `fold-val` (docs/findings.md, "The pick
    /// bank"): the 4 nearest of a shortlist of 4096 re-ranked with shape weight 30, placing where
    /// they did.
    pub fn new(bank: PickBank) -> Result<Self, TaskError> {
        Ok(Self::over(Arc::new(LoadedBank::new(bank)?)))
    }

    fn over(shared: Arc<LoadedBank>) -> Self {
        Self {
            shared,
            neighbours: 4,
            agree_steps: 2,
            min_flow: 0.01,
            shape_weight: 30.0,
            shortlist: 4096,
            place_from_examples: true,
            rigid_shape: false,
            turn_search: false,
        }
    }

    /// The selector over the bank at `path`. The bank and its symmetric copies (about 230 MB
    /// and 0.45 s for the shipped one) are made once per process and file: `eval` builds a
    /// policy per episode, and every one shares them.
    pub fn load(path: &Path) -> Result<Self, TaskError> {
        static LOADED: Mutex<Option<(BankFile, Arc<LoadedBank>)>> = Mutex::new(None);
        let meta = std::fs::metadata(path).ok();
        let file = BankFile {
            path: path.to_owned(),
            len: meta.as_ref().map_or(0, |m| m.len()),
            modified: meta.and_then(|m| m.modified().ok()),
        };
        // A poisoned lock only means another thread panicked while loading: load afresh.
        let mut slot = LOADED.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((f, shared)) = slot.as_ref()
            && *f == file
        {
            return Ok(Self::over(Arc::clone(shared)));
        }
        let shared = Arc::new(LoadedBank::new(PickBank::load(path)?)?);
        *slot = Some((file, Arc::clone(&shared)));
        Ok(Self::over(shared))
    }

    fn check_towel(&self, mesh: &ClothMesh) -> Result<(), TaskError> {
        let bank = &self.shared.bank;
        if (mesh.rows, mesh.cols) != (bank.rows, bank.cols) {
            return Err(PolicyError::BankTowel {
                bank_rows: bank.rows,
                bank_cols: bank.cols,
                rows: mesh.rows,
                cols: mesh.cols,
            }
            .at("ffan:picks=bank"));
        }
        Ok(())
    }

    /// The pick particles most of the nearest examples agree on (ties: the nearer example's),
    /// where those examples placed them, and the distances of the examples consulted.
    pub fn choose(
        &mut self,
        positions: &[Point3<f32>],
        flow: &[Vector3<f32>],
        goal_cloud: &[Point3<f32>],
        mesh: &ClothMesh,
    ) -> Result<BankChoice, TaskError> {
        if flow.len() != positions.len() {
            return Err(TaskError::ParticleCountMismatch {
                what: "flow",
                expected: positions.len(),
                got: flow.len(),
            });
        }
        self.check_towel(mesh)?;
        let goal: Vec<Point3<f32>> = positions.iter().zip(flow).map(|(p, f)| p + f).collect();
        let (start, goal) = self.shared.bank.describe(positions, &goal)?;
        let query: Vec<f32> = start.iter().chain(&goal).flatten().copied().collect();
        let (k, steps, cols) = (self.neighbours, self.agree_steps as i64, mesh.cols as i64);
        let (weight, shortlist) = (self.shape_weight, self.shortlist.max(k));
        let rigid = self.rigid_shape;
        let centre = self.shared.bank.centre(positions);
        let search = &self.shared.search;
        // The goal cloud in the descriptors' frame.
        let cloud: Vec<Point3<f32>> =
            goal_cloud.iter().map(|p| Point3::new(p.x - centre.0, p.y - centre.1, p.z)).collect();
        let near = if self.turn_search && !cloud.is_empty() {
            turned_nearest(search, &query, &cloud, weight.max(1.0), k)?
        } else if weight > 0.0 && !cloud.is_empty() {
            let mut near = search.nearest(&query, shortlist);
            let index = clothcorr_geom::NearestPoints::new(&cloud)?;
            near.par_iter_mut().for_each(|(i, d)| {
                let pts = search.goal_points(*i);
                let shape = if rigid {
                    rigid_shape_distance(&pts, &cloud, &index)
                } else {
                    index.mean_distance(&pts)
                };
                *d += weight * shape;
            });
            near.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
            near.truncate(k);
            near
        } else {
            search.nearest(&query, k)
        };
        let close = |a: i32, b: i32| {
            let (a, b) = (a as i64, b as i64);
            (a / cols - b / cols).abs() <= steps && (a % cols - b % cols).abs() <= steps
        };
        // Whether b's arms agree with a's: `Some(false)` in the same order, `Some(true)` swapped.
        let agree = |a: [i32; 2], b: [i32; 2]| match (a[1] < 0, b[1] < 0) {
            (true, true) => close(a[0], b[0]).then_some(false),
            (false, false) if close(a[0], b[0]) && close(a[1], b[1]) => Some(false),
            (false, false) if close(a[0], b[1]) && close(a[1], b[0]) => Some(true),
            _ => None,
        };
        let votes = |i: usize| {
            near.iter().filter(|&&(j, _)| agree(search.picks[i], search.picks[j]).is_some()).count()
        };
        // The most votes wins; of equal votes, the nearest.
        let best = near
            .iter()
            .map(|&(i, _)| (i, votes(i)))
            .fold(None, |b: Option<(usize, usize)>, c| match b {
                Some(b) if b.1 >= c.1 => Some(b),
                _ => Some(c),
            })
            .map_or(0, |(i, _)| i);
        let chosen = search.picks[best];
        let arms = if chosen[1] < 0 { 1 } else { 2 };
        let mut sum = [Vector3::<f32>::zeros(); 2];
        let mut count = 0.0f32;
        for &(j, _) in &near {
            if let Some(swapped) = agree(chosen, search.picks[j]) {
                let q = search.places[j];
                let q = if swapped { [q[1], q[0]] } else { q };
                for (s, p) in sum.iter_mut().zip(q) {
                    *s += Vector3::from(p);
                }
                count += 1.0;
            }
        }
        let places = sum[..arms]
            .iter()
            .map(|s| {
                let q = s / count.max(1.0);
                Point3::new(q.x + centre.0, q.y + centre.1, q.z)
            })
            .collect();
        Ok(BankChoice {
            picks: chosen[..arms].iter().map(|&k| k as usize).collect(),
            places,
            distances: near.iter().map(|n| n.1).collect(),
        })
    }
}

/// Examples the turn-invariant histogram shortlists for `bank-turn`.
const TURN_SHORTLIST: usize = 512;
/// Coarse turns tried per copy (the whole circle in 10° steps), and the copies whose best
/// turn is refined (to 1°) and labelled.
const TURN_STEPS: usize = 36;
const TURN_REFINED: usize = 64;

/// `bank-turn`'s ranking ([`BankPicks::turn_search`]): the `k` best copies and their scores.
/// A copy's score is the shape weight × its shape distance at its best turn, plus the distance
/// of its turned goal descriptor from the query's (observation + flow: the flow says which
/// particle went where, which the cloud's shape cannot, since a flat towel's copies fold to
/// the same shapes), plus its observation descriptor's distance.
fn turned_nearest(
    search: &SearchBank,
    query: &[f32],
    cloud: &[Point3<f32>],
    weight: f32,
    k: usize,
) -> Result<Vec<(usize, f32)>, TaskError> {
    let index = clothcorr_geom::NearestPoints::new(cloud)?;
    let want = shape_histogram(cloud);
    let centre = xy_centre(cloud);
    let m = search.points();
    let mut by_hist: Vec<(usize, f32)> = search
        .histograms
        .iter()
        .enumerate()
        .map(|(i, h)| (i, h.iter().zip(&want).map(|(a, b)| (a - b).abs()).sum()))
        .collect();
    let list = TURN_SHORTLIST.min(by_hist.len());
    by_hist.select_nth_unstable_by(list - 1, |a, b| a.1.total_cmp(&b.1));
    by_hist.truncate(list);
    by_hist.sort_by_key(|&(i, _)| i);
    let mean_distance = |a: &[f32], b: &[f32]| point_distance_sum(a, b) / m.max(1) as f32;
    let shape = |pts: &[Point3<f32>], angle: f32| {
        let turned = turn_onto(pts, angle, centre);
        index.mean_distance(&turned)
    };
    // Each copy at its best coarse turn.
    let mut coarse: Vec<(usize, f32, f32)> = by_hist
        .par_iter()
        .map(|&(i, _)| {
            let pts = search.goal_points(i);
            (0..TURN_STEPS)
                .map(|j| {
                    let angle = (j as f32 * 360.0 / TURN_STEPS as f32 - 180.0).to_radians();
                    (i, angle, shape(&pts, angle))
                })
                .fold((i, 0.0, f32::INFINITY), |b, c| if c.2 < b.2 { c } else { b })
        })
        .collect();
    coarse.sort_by(|a, b| a.2.total_cmp(&b.2).then(a.0.cmp(&b.0)));
    coarse.truncate(TURN_REFINED.max(k));
    let mut best: Vec<(usize, f32)> = coarse
        .par_iter()
        .map(|&(i, angle, _)| {
            let pts = search.goal_points(i);
            let (angle, d) = (-5..=5)
                .map(|d| {
                    let a = angle + (d as f32).to_radians();
                    (a, shape(&pts, a))
                })
                .fold((angle, f32::INFINITY), |b, c| if c.1 < b.1 { c } else { b });
            // The copy's goal descriptor as the turn puts it, against observation + flow.
            let turned: Vec<f32> =
                turn_onto(&pts, angle, centre).iter().flat_map(|p| [p.x, p.y, p.z]).collect();
            let label = mean_distance(&turned, &query[3 * m..]);
            let start = mean_distance(search.start_of(i), query);
            (i, weight * d + label + start)
        })
        .collect();
    best.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
    best.truncate(k);
    Ok(best)
}

/// Radial bins of [`shape_histogram`] (2 cm each).
const RADIAL_BINS: usize = 12;
/// A point higher than this lies on another layer of cloth, m (the table's layer sits at
/// 2.5 mm, the next one 5 mm above it).
const RAISED_M: f32 = 0.005;

/// How a goal's points spread about their xy centroid, for the layer on the table and for the
/// raised ones (each a share of all points in 2 cm rings): unchanged by a turn about z, so that
/// `bank-turn` can shortlist examples before it tries turns.
fn shape_histogram(points: &[Point3<f32>]) -> [f32; 2 * RADIAL_BINS] {
    let mut h = [0.0f32; 2 * RADIAL_BINS];
    let n = points.len().max(1) as f32;
    let c = xy_centre(points);
    for p in points {
        let r = (p.xy().coords - c).norm();
        let bin = ((r / 0.02) as usize).min(RADIAL_BINS - 1);
        h[bin + if p.z > RAISED_M { RADIAL_BINS } else { 0 }] += 1.0 / n;
    }
    h
}

/// `points` (an example's goal descriptor) turned by `angle` about their xy centroid and moved
/// onto `centre` (the goal cloud's); z is kept.
fn turn_onto(
    points: &[Point3<f32>],
    angle: f32,
    centre: nalgebra::Vector2<f32>,
) -> Vec<Point3<f32>> {
    let c = xy_centre(points);
    let turn = nalgebra::Rotation2::new(angle);
    points
        .iter()
        .map(|p| {
            let xy = turn * (p.xy().coords - c) + centre;
            Point3::new(xy.x, xy.y, p.z)
        })
        .collect()
}

/// The sum over point pairs of their distance, for two xyz-flattened clouds (the shorter's
/// length).
fn point_distance_sum(a: &[f32], b: &[f32]) -> f32 {
    a.chunks_exact(3)
        .zip(b.chunks_exact(3))
        .map(|(a, b)| {
            let (x, y, z) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
            (x * x + y * y + z * z).sqrt()
        })
        .sum()
}

/// Rounds of ICP (planar) in [`rigid_shape_distance`].
const SHAPE_ICP_ROUNDS: usize = 4;

/// The mean distance from `points` to `cloud` after a planar rigid ICP of `points` onto it
/// (rotation about z, translation in xy; a few rounds from the identity).
fn rigid_shape_distance(
    points: &[Point3<f32>],
    cloud: &[Point3<f32>],
    index: &clothcorr_geom::NearestPoints,
) -> f32 {
    let mut moved = points.to_vec();
    for _ in 0..SHAPE_ICP_ROUNDS {
        let matched: Vec<Point3<f32>> = moved.iter().map(|p| cloud[index.nearest(p).0]).collect();
        match clothcorr_geom::fit_rigid_planar(&moved, &matched, None) {
            Ok(t) => moved.iter_mut().for_each(|p| *p = t * *p),
            Err(_) => break,
        }
    }
    index.mean_distance(&moved)
}

/// What [`BankPicks::choose`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct BankChoice {
    /// The picked particles (one or two).
    pub picks: Vec<usize>,
    /// Where the examples that agree on those picks placed them, on average (world frame).
    pub places: Vec<Point3<f32>>,
    /// The ranking scores of the examples consulted, best first, m: the descriptor distance,
    /// plus the shape term when it is on (the settings' weight × a mean distance).
    pub distances: Vec<f32>,
}

impl PickSelector for BankPicks {
    fn name(&self) -> &str {
        "pick-bank"
    }

    fn select(
        &mut self,
        positions: &[Point3<f32>],
        flow: &[Vector3<f32>],
        goal: &[Point3<f32>],
        mesh: &ClothMesh,
    ) -> Result<Option<PickPlace>, TaskError> {
        let choice = self.choose(positions, flow, goal, mesh)?;
        let Some(&first) = choice.picks.first() else { return Ok(None) };
        if self.place_from_examples {
            let arms = choice
                .picks
                .iter()
                .zip(&choice.places)
                .map(|(&k, q)| Arm { pick: positions[k], place: Point3::new(q.x, q.y, 0.0) })
                .collect();
            return Ok(Some(PickPlace { arms }));
        }
        // The examples already decided one arm or two: no separation rule on top.
        let second = choice.picks.get(1).copied();
        Ok(Some(action_from_picks(positions, flow, first, second, 0.0, self.min_flow)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat(mesh: &ClothMesh) -> Vec<Point3<f32>> {
        (0..mesh.len())
            .map(|k| {
                let (i, j) = ((k / mesh.cols) as f32, (k % mesh.cols) as f32);
                Point3::new(j * mesh.spacing - 0.1, i * mesh.spacing - 0.1, 0.0)
            })
            .collect()
    }

    /// Particle `pick` laid across the towel's centre (a crude fold: everything within 3
    /// spacings of it moves with it).
    fn fold_of(mesh: &ClothMesh, start: &[Point3<f32>], pick: usize) -> Vec<Point3<f32>> {
        let c = start.iter().fold(Vector3::zeros(), |s, p| s + p.coords) / start.len() as f32;
        let d = 1.6 * (Point3::from(c) - start[pick]);
        let d = Vector3::new(d.x, d.y, 0.0);
        start
            .iter()
            .map(|p| {
                if (p - start[pick]).norm() < 3.5 * mesh.spacing {
                    p + d + Vector3::new(0.0, 0.0, 0.01)
                } else {
                    *p
                }
            })
            .collect()
    }

    /// A 12 × 12 towel, flat, and a bank holding its fold of corner 0.
    fn corner_bank() -> (ClothMesh, Vec<Point3<f32>>, PickBank) {
        let mesh = ClothMesh::grid(12, 12, 0.02).unwrap();
        let start = flat(&mesh);
        let mut bank = PickBank::new(&mesh, 6);
        let goal0 = fold_of(&mesh, &start, 0);
        bank.push(&start, &goal0, &[0], &[[goal0[0].x, goal0[0].y, 0.0]]).unwrap();
        (mesh, start, bank)
    }

    #[test]
    fn even_indices_are_symmetric_and_keep_the_ends() {
        for (n, m) in [(48, 12), (10, 4), (7, 7), (5, 1)] {
            let ix = even_indices(n, m);
            assert!(ix.contains(&0) && ix.contains(&(n - 1)) || m == 1, "{ix:?}");
            for &i in &ix {
                assert!(ix.contains(&(n - 1 - i)), "{n} {m} {ix:?}");
            }
        }
    }

    #[test]
    fn the_example_of_a_corner_is_found_for_every_corner_and_round_trips() {
        // One fold, of corner 0; its symmetric copies cover the other three corners.
        let (mesh, start, mut bank) = corner_bank();
        bank.push(&start, &start, &[5 * 12 + 6], &[[0.0; 3]]).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bank.npz");
        bank.save(&path).unwrap();
        let loaded = PickBank::load(&path).unwrap();
        assert_eq!(loaded, bank);
        let mut picks = BankPicks::new(loaded).unwrap();
        picks.neighbours = 1;
        for corner in [0, 11, 132, 143] {
            let goal = fold_of(&mesh, &start, corner);
            let flow: Vec<Vector3<f32>> = goal.iter().zip(&start).map(|(g, s)| g - s).collect();
            let c = picks.choose(&start, &flow, &goal, &mesh).unwrap();
            assert_eq!(c.picks, vec![corner], "{c:?}");
            assert!(c.distances[0] < 1e-4, "{c:?}");
            // The example's place, carried to this corner by the symmetry, is this goal's.
            assert!((c.places[0].xy() - goal[corner].xy()).norm() < 1e-5, "{c:?}");
            let a = picks.select(&start, &flow, &goal, &mesh).unwrap().unwrap();
            assert!((a.arms[0].pick - start[corner]).norm() < 1e-6);
        }
        // A towel of another size is an error naming the fix.
        let other = ClothMesh::grid(10, 10, 0.02).unwrap();
        let s = flat(&other);
        let f = vec![Vector3::zeros(); s.len()];
        let e = picks.choose(&s, &f, &s, &other).unwrap_err().to_string();
        assert!(e.contains("12×12") && e.contains("train pickbank"), "{e}");
    }

    #[test]
    fn a_turned_goal_is_found_by_the_turn_search_and_labelled_by_the_flow() {
        let (mesh, start, bank) = corner_bank();
        // Turn corner 11's fold by 35° about its centroid: the fixed frame cannot match it.
        let goal = fold_of(&mesh, &start, 11);
        let n = goal.len() as f32;
        let c = goal.iter().fold(Vector3::zeros(), |s, p| s + p.coords) / n;
        let turn = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), 35f32.to_radians());
        let turned: Vec<Point3<f32>> =
            goal.iter().map(|p| Point3::from(c + turn * (p.coords - c))).collect();
        let pts: Vec<Point3<f32>> = turned.iter().map(|p| Point3::new(p.x, p.y, p.z)).collect();
        assert!(
            shape_histogram(&pts)
                .iter()
                .zip(shape_histogram(&goal).iter())
                .all(|(a, b)| (a - b).abs() < 0.05),
            "the histogram barely changes under a turn"
        );
        let flow: Vec<Vector3<f32>> = turned.iter().zip(&start).map(|(g, s)| g - s).collect();
        let mut picks = BankPicks::new(bank).unwrap();
        picks.neighbours = 1;
        picks.turn_search = true;
        let found = picks.choose(&start, &flow, &turned, &mesh).unwrap();
        assert_eq!(found.picks, vec![11], "{found:?}");
        // The same exact flow without the turn search finds the fold but not as well.
        picks.turn_search = false;
        let fixed = picks.choose(&start, &flow, &turned, &mesh).unwrap();
        assert!(found.distances[0] < fixed.distances[0], "{found:?} {fixed:?}");
    }

    #[test]
    fn malformed_banks_and_clouds_are_errors() {
        let mesh = ClothMesh::grid(6, 6, 0.02).unwrap();
        let start = flat(&mesh);
        let mut bank = PickBank::new(&mesh, 3);
        let q = [[0.0; 3]];
        assert!(bank.push(&start, &start, &[], &[]).is_err());
        assert!(bank.push(&start, &start, &[36], &q).is_err());
        assert!(bank.push(&start, &start, &[0], &[]).is_err());
        assert!(bank.push(&start[1..], &start, &[0], &q).is_err());
        let mut nan = start.clone();
        nan[3].x = f32::NAN;
        assert!(bank.push(&start, &nan, &[0], &q).is_err());
        assert!(bank.push(&start, &start, &[0], &[[f32::NAN, 0.0, 0.0]]).is_err());
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bank.npz");
        std::fs::write(&path, b"not a bank").unwrap();
        assert!(matches!(PickBank::load(&path), Err(TaskError::Malformed { .. })));
        let missing = PickBank::load(&dir.path().join("none.npz")).unwrap_err().to_string();
        assert!(missing.contains("train pickbank"), "{missing}");
        // An empty bank cannot be written and read back as a usable one.
        bank.save(&path).unwrap();
        assert!(PickBank::load(&path).is_err());
        // Nor can one that claims a towel too large to lay out.
        let huge = PickBank {
            rows: 1 << 16,
            cols: 1 << 16,
            points: vec![0],
            examples: vec![BankExample {
                start: vec![[0.0; 3]],
                goal: vec![[0.0; 3]],
                picks: [0, -1],
                places: [[0.0; 3]; 2],
            }],
        };
        huge.save(&path).unwrap();
        let e = PickBank::load(&path).unwrap_err().to_string();
        assert!(e.contains("too large"), "{e}");
    }
}
