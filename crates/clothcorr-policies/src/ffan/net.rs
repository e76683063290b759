//! The learned parts of FFAN: 3DFlowNet as a [`FlowEstimator`] and 3DPickNet1/2 as a
//! [`PickSelector`], loaded from the models folder.

use std::path::{Path, PathBuf};

use burn::tensor::{Device, Tensor, TensorData};
use clothcorr_nets::NetsError;
use clothcorr_nets::layers::GraphEdges;
use clothcorr_nets::models::{FlowNet3d, PickNet3d, PickOutput, mesh_graph};
use clothcorr_nets::weights::load_model;
use clothcorr_sim::{ClothMesh, PickPlace};
use clothcorr_tasks::TaskError;
use nalgebra::{Point3, Vector3};

use super::features::{first_pick_channel, goal_layer_channels, pick_features, takes_goal_layers};
use super::symmetry::{Symmetries, Symmetry, symmetries_of, xy_centre};
use super::{FlowEstimator, PickSelector, action_from_picks, towel_side};
use crate::{OracleFlowParams, PolicyError, longest_flow_apart};

/// The folder weights are looked up in: `$CLOTHCORR_MODELS`, else `models/`.
pub fn models_dir() -> PathBuf {
    std::env::var_os("CLOTHCORR_MODELS")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("models"))
}

/// 3DFlowNet's weights file in `dir`.
pub fn flownet_path(dir: &Path) -> PathBuf {
    dir.join("flownet.safetensors")
}

/// The weights of the 3DFlowNet FFAN's second pass uses (on the goal aligned by RANSAC) in
/// `dir`, when there: the net fine-tuned on aligned goals only (docs/ffan.md).
pub fn aligned_flownet_path(dir: &Path) -> PathBuf {
    dir.join("flownet_aligned.safetensors")
}

/// 3DPickNet1's and 3DPickNet2's weights files in `dir`.
pub fn picknet_paths(dir: &Path) -> [PathBuf; 2] {
    [dir.join("picknet1.safetensors"), dir.join("picknet2.safetensors")]
}

/// The pick nets trained on aligned goals only, which FFAN uses beside `flownet_aligned` when
/// the goal needed no turning (docs/ffan.md).
pub fn aligned_picknet_paths(dir: &Path) -> [PathBuf; 2] {
    [dir.join("picknet1_aligned.safetensors"), dir.join("picknet2_aligned.safetensors")]
}

/// The files of ensemble member `k` (2, 3, ...) beside a pair of pick-net files:
/// `picknet1_aligned.safetensors` → `picknet1_aligned_m2.safetensors`.
pub fn member_paths(base: &[PathBuf; 2], k: usize) -> [PathBuf; 2] {
    base.clone().map(|p| {
        let stem = p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        p.with_file_name(format!("{stem}_m{k}.safetensors"))
    })
}

/// One 3DPickNet from its weights file.
fn load_pick_net(path: &Path) -> Result<PickNet3d, TaskError> {
    load_model::<PickNet3d>(path, &Device::default()).map(|m| m.0).map_err(|source| {
        PolicyError::Weights {
            what: "3DPickNet",
            path: path.to_owned(),
            source,
            fix: "retrain with `clothcorr train picknet`",
        }
        .at("ffan")
    })
}

/// An error unless a pick net's input channels are one of `expected`.
fn check_pick_inputs(
    path: &Path,
    what: &'static str,
    channels: usize,
    expected: &[usize],
) -> Result<(), TaskError> {
    if expected.contains(&channels) {
        return Ok(());
    }
    let wanted: Vec<String> = expected.iter().map(|c| c.to_string()).collect();
    Err(PolicyError::Weights {
        what,
        path: path.to_owned(),
        source: NetsError::WeightsMismatch {
            path: path.to_owned(),
            details: format!(
                "the net takes {channels} input channels, {what} here takes {} (picknet1 and \
                 picknet2 files swapped, or a pair from different trainings?)",
                wanted.join(" or ")
            ),
        },
        fix: "keep picknet1*/picknet2* files of one `clothcorr train picknet` run together",
    }
    .at("ffan"))
}

fn net_err(net: &'static str) -> impl Fn(NetsError) -> TaskError {
    move |source| PolicyError::Net { net, source }.at("ffan")
}

fn output_err(net: &'static str) -> impl Fn(burn::tensor::DataError) -> TaskError {
    move |e| PolicyError::Output { net, problem: format!("{e:?}") }.at("ffan")
}

/// The mesh graph for `mesh`, cached while the mesh stays the same.
struct GraphCache {
    key: Option<(usize, usize, usize)>,
    graph: Option<GraphEdges>,
}

impl GraphCache {
    fn get(&mut self, mesh: &ClothMesh, device: &Device) -> Result<&GraphEdges, TaskError> {
        let key = (mesh.rows, mesh.cols, mesh.edges.len());
        if self.key != Some(key) || self.graph.is_none() {
            let g =
                mesh_graph(mesh.len(), &mesh.edges, device).map_err(net_err("the mesh graph"))?;
            self.graph = Some(g);
            self.key = Some(key);
        }
        self.graph.as_ref().ok_or_else(|| {
            PolicyError::Output { net: "the mesh graph", problem: "not built".into() }.at("ffan")
        })
    }
}

fn flat(points: &[Point3<f32>]) -> Vec<f32> {
    points.iter().flat_map(|p| [p.x, p.y, p.z]).collect()
}

fn to_host(t: Tensor<3>) -> Result<Vec<f32>, TaskError> {
    t.into_data().convert::<f32>().try_into_vec::<f32>().map_err(output_err("3DFlowNet"))
}

/// 3DFlowNet as a flow estimator (one forward pass per call; FFAN iterates).
pub struct NetFlow {
    model: FlowNet3d,
    device: Device,
    graph: GraphCache,
}

impl NetFlow {
    /// Loads the weights at `path`.
    pub fn load(path: &Path) -> Result<Self, TaskError> {
        let device = Device::default();
        let (model, _) =
            load_model::<FlowNet3d>(&device_path(path)?, &device).map_err(|source| {
                PolicyError::Weights {
                    what: "3DFlowNet",
                    path: path.to_owned(),
                    source,
                    fix: "train it with `clothcorr train flownet` or pass flow=gt",
                }
                .at("ffan")
            })?;
        Ok(Self { model, device, graph: GraphCache { key: None, graph: None } })
    }
}

fn device_path(path: &Path) -> Result<PathBuf, TaskError> {
    if path.is_file() {
        Ok(path.to_owned())
    } else {
        Err(PolicyError::Missing {
            what: "3DFlowNet weights",
            path: path.to_owned(),
            fix: "train them with `clothcorr train flownet` (or set CLOTHCORR_MODELS), or pass flow=gt",
        }
        .at("ffan"))
    }
}

impl FlowEstimator for NetFlow {
    fn name(&self) -> &str {
        "net"
    }

    fn flow(
        &mut self,
        obs: &[Point3<f32>],
        goal: &[Point3<f32>],
        mesh: &ClothMesh,
    ) -> Result<Vec<Vector3<f32>>, TaskError> {
        super::check_clouds_of(obs, goal, mesh)?;
        let n = obs.len();
        let graph = self.graph.get(mesh, &self.device)?;
        let t = |v: Vec<f32>| Tensor::<3>::from_data(TensorData::new(v, [1, n, 3]), &self.device);
        let out =
            self.model.forward(t(flat(obs)), t(flat(goal)), graph).map_err(net_err("3DFlowNet"))?;
        let v = to_host(out)?;
        Ok(v.chunks_exact(3).map(|c| Vector3::new(c[0], c[1], c[2])).collect())
    }
}

/// 3DPickNet1 → first pick; 3DPickNet2 on the Gaussian of the first → second pick; one arm when
/// PickNet2's arm score is low, the picks are close or the second's flow is short.
pub struct NetPicks {
    net1: PickNet3d,
    net2: PickNet3d,
    device: Device,
    graph: GraphCache,
    /// One arm when PickNet2's arm score ([`PickScores::arm_score`]) is below this: set on
    /// loading by how PickNet2's output is read, 0.2 for a sigmoid net (FabricFlowNet's best
    /// probability) and 0.5 for a softmax one (half its mass on particles, the rest on "no
    /// pick").
    pub min_second: f32,
    /// One arm when the picks are closer than this in xy, m (FabricFlowNet: 30 px ≈ 8 cm).
    pub min_separation: f32,
    /// One arm when the second's flow is shorter than this, m.
    pub min_flow: f32,
    /// Where a second arm picks: PickNet2's argmax (the thesis), or, with `second-pick=flow`,
    /// the longest flow at least a third of the towel from the first pick (the generator's
    /// second arms lie that far, on the flap, and the flap's far corner moves most);
    /// PickNet2 still decides whether there is a second arm.
    pub second_by_flow: bool,
    /// Average each net's scores over these symmetries of the towel (`pick-sym=mesh|grid`):
    /// test-time augmentation, as [`super::SymmetrizedFlow`] does for the flow; `None`: one
    /// forward per net.
    pub symmetries: Option<Symmetries>,
    /// More (PickNet1, PickNet2) pairs whose scores are averaged with the first pair's
    /// (`members=N`, an ensemble; [`NetPicks::add_member_files`]).
    members: Vec<(PickNet3d, PickNet3d)>,
    symmetry_cache: Option<((usize, usize), Vec<Symmetry>)>,
}

impl NetPicks {
    /// Loads both nets from `dir`; `None` when their files are not there.
    pub fn load(dir: &Path) -> Result<Option<Self>, TaskError> {
        Self::load_files(picknet_paths(dir))
    }

    /// Loads 3DPickNet1 and 3DPickNet2 from these two files; `None` when they are not there.
    pub fn load_files([p1, p2]: [PathBuf; 2]) -> Result<Option<Self>, TaskError> {
        if !(p1.is_file() && p2.is_file()) {
            return Ok(None);
        }
        let (net1, net2) = (load_pick_net(&p1)?, load_pick_net(&p2)?);
        // PickNet1 reads `[xyz, flow]` (6) or `[xyz, flow, goal layers]` (8); PickNet2 the same
        // plus the Gaussian at the first pick. Swapped or mixed files fail here, not in burn.
        check_pick_inputs(&p1, "3DPickNet1", net1.in_channels(), &[6, 8])?;
        check_pick_inputs(&p2, "3DPickNet2", net2.in_channels(), &[net1.in_channels() + 1])?;
        Ok(Some(Self::from_nets(net1, net2)))
    }

    /// 3DPickNet1 and 3DPickNet2 as they are, with the loading defaults.
    pub fn from_nets(net1: PickNet3d, net2: PickNet3d) -> Self {
        let min_second = match net2.output() {
            PickOutput::Sigmoid => 0.2,
            PickOutput::Softmax => 0.5,
        };
        Self {
            net1,
            net2,
            device: Device::default(),
            graph: GraphCache { key: None, graph: None },
            min_second,
            min_separation: 0.08,
            min_flow: 0.01,
            second_by_flow: false,
            symmetries: None,
            members: Vec::new(),
            symmetry_cache: None,
        }
    }

    /// Adds the nets in these two files as an ensemble member (`NetPicks::members`); they
    /// must take the same inputs and read their outputs the same way as the first pair.
    pub fn add_member_files(&mut self, [p1, p2]: [PathBuf; 2]) -> Result<(), TaskError> {
        let load = |p: &Path| {
            if !p.is_file() {
                return Err(PolicyError::Missing {
                    what: "ensemble member",
                    path: p.to_owned(),
                    fix: "train one with `clothcorr train picknet` (another --seed) and name it so, or lower members=N",
                }
                .at("ffan"));
            }
            load_pick_net(p)
        };
        let (net1, net2) = (load(&p1)?, load(&p2)?);
        let same = |a: &PickNet3d, b: &PickNet3d| {
            a.in_channels() == b.in_channels() && a.output() == b.output()
        };
        if !(same(&net1, &self.net1) && same(&net2, &self.net2)) {
            return Err(PolicyError::MemberMismatch { path: p1 }.at("ffan"));
        }
        self.members.push((net1, net2));
        Ok(())
    }
}

impl PickSelector for NetPicks {
    fn name(&self) -> &str {
        "picknet"
    }

    fn select(
        &mut self,
        positions: &[Point3<f32>],
        flow: &[Vector3<f32>],
        goal: &[Point3<f32>],
        mesh: &ClothMesh,
    ) -> Result<Option<PickPlace>, TaskError> {
        let scores = self.scores(positions, flow, goal, mesh)?;
        Ok(Some(self.action_of(&scores, positions, flow, mesh)))
    }

    /// The nets' own choice first; then, for each of PickNet1's `firsts` best particles (at
    /// least 1.5 mesh spacings apart), one arm and a second arm at each of PickNet2's
    /// `seconds` best particles given that first (as far apart, and far enough from the
    /// first for two arms); duplicates dropped.
    fn candidates(
        &mut self,
        positions: &[Point3<f32>],
        flow: &[Vector3<f32>],
        goal: &[Point3<f32>],
        mesh: &ClothMesh,
        firsts: usize,
        seconds: usize,
    ) -> Result<Vec<PickPlace>, TaskError> {
        let x = self.inputs(positions, flow, goal, mesh)?;
        let own = self.scores_of(&x, positions)?;
        let mut out = vec![self.action_of(&own, positions, flow, mesh)];
        let far = self.min_separation;
        let apart = 1.5 * mesh.spacing;
        for f in top_k_apart(&own.first_probabilities, firsts, positions, apart, |_| true) {
            // PickNet2 given the nets' own first pick has already run.
            let rerun;
            let p2 = if f == own.first {
                &own.second_probabilities
            } else {
                rerun = self.run(&x, positions, Some(f))?;
                &rerun
            };
            let pf = positions[f].xy();
            let near_enough = |k: usize| (positions[k].xy() - pf).norm() >= far;
            let mut seconds_of_f = vec![None];
            seconds_of_f.extend(
                top_k_apart(p2, seconds, positions, apart, near_enough).into_iter().map(Some),
            );
            for s in seconds_of_f {
                let a = action_from_picks(positions, flow, f, s, far, self.min_flow);
                if !out.contains(&a) {
                    out.push(a);
                }
            }
        }
        Ok(out)
    }
}

/// What 3DPickNet1/2 say about one observation and flow.
#[derive(Debug, Clone)]
pub struct PickScores {
    /// PickNet1's probability per particle, and its argmax.
    pub first_probabilities: Vec<f32>,
    /// The argmax of `first_probabilities`: the first pick's particle.
    pub first: usize,
    /// PickNet2's probability per particle (given `first`), and its argmax.
    pub second_probabilities: Vec<f32>,
    /// The argmax of `second_probabilities`: the second pick's particle, if a second arm is used.
    pub second: usize,
    /// How PickNet2's output is read.
    pub output: PickOutput,
}

impl PickScores {
    /// Whether PickNet2 asks for a second arm: its best probability (a sigmoid net), or the
    /// mass its particles hold (a softmax net: the rest is "no pick"), is at least `threshold`.
    pub fn two_arms(&self, threshold: f32) -> bool {
        self.arm_score() >= threshold
    }

    /// PickNet2's best probability (sigmoid) or its particles' mass (softmax).
    pub fn arm_score(&self) -> f32 {
        match self.output {
            PickOutput::Sigmoid => self.second_probabilities[self.second],
            PickOutput::Softmax => self.second_mass(),
        }
    }

    /// Σ of PickNet2's probabilities over the particles.
    pub fn second_mass(&self) -> f32 {
        self.second_probabilities.iter().sum()
    }
}

/// One observation's inputs to the pick nets, prepared once for several PickNet2 runs.
struct PickInputs {
    n: usize,
    obs: Vec<f32>,
    flow: Vec<f32>,
    layers: Option<Vec<[f32; 2]>>,
    graph: GraphEdges,
    /// The copies the scores are averaged over ([`NetPicks::symmetries`]); empty: the inputs
    /// as they are.
    copies: Vec<TurnedInputs>,
}

/// The pick nets' inputs for one symmetric copy of the towel.
struct TurnedInputs {
    symmetry: Symmetry,
    obs: Vec<f32>,
    flow: Vec<f32>,
    layers: Option<Vec<[f32; 2]>>,
}

impl NetPicks {
    fn inputs(
        &mut self,
        positions: &[Point3<f32>],
        flow: &[Vector3<f32>],
        goal: &[Point3<f32>],
        mesh: &ClothMesh,
    ) -> Result<PickInputs, TaskError> {
        let n = positions.len();
        if n != mesh.len() || flow.len() != n {
            return Err(TaskError::ParticleCountMismatch {
                what: "pick input",
                expected: mesh.len(),
                got: n,
            });
        }
        // Nets trained with `--goal-layers` take two more channels from the goal cloud.
        let layers = takes_goal_layers(&self.net1)
            .then(|| goal_layer_channels(positions, goal, mesh.spacing));
        let flat_field = |f: &[Vector3<f32>]| f.iter().flat_map(|f| [f.x, f.y, f.z]).collect();
        let copies = match self.symmetries {
            None => Vec::new(),
            Some(which) => {
                let key = (mesh.rows, mesh.cols);
                if self.symmetry_cache.as_ref().is_none_or(|(k, _)| *k != key) {
                    self.symmetry_cache = Some((key, symmetries_of(mesh, which)));
                }
                let syms = self.symmetry_cache.as_ref().map_or(&[][..], |(_, s)| s.as_slice());
                let centre = xy_centre(positions);
                syms.iter()
                    .map(|s| TurnedInputs {
                        symmetry: s.clone(),
                        obs: flat(&s.map_cloud(positions, centre)),
                        flow: flat_field(&s.map_field(flow)),
                        layers: layers.as_deref().map(|l| s.map_values(l)),
                    })
                    .collect()
            }
        };
        Ok(PickInputs {
            n,
            obs: flat(positions),
            flow: flat_field(flow),
            layers,
            graph: self.graph.get(mesh, &self.device)?.clone(),
            copies,
        })
    }

    /// One net's probability per particle; `first`: PickNet2 given that first pick.
    fn run(
        &self,
        x: &PickInputs,
        positions: &[Point3<f32>],
        first: Option<usize>,
    ) -> Result<Vec<f32>, TaskError> {
        let g = first.map(|k| first_pick_channel(positions, k));
        let nets: Vec<&PickNet3d> = std::iter::once((&self.net1, &self.net2))
            .chain(self.members.iter().map(|(a, b)| (a, b)))
            .map(|(a, b)| if first.is_some() { b } else { a })
            .collect();
        // Every member's probabilities on the same features, averaged.
        let forward = |feats: Vec<f32>| -> Result<Vec<f32>, TaskError> {
            let mut total = vec![0.0f32; x.n];
            for net in &nets {
                let c = net.in_channels();
                if feats.len() != x.n * c {
                    return Err(PolicyError::Output {
                        net: "3DPickNet",
                        problem: format!(
                            "{} features for {} points, the net takes {c} channels a point",
                            feats.len(),
                            x.n
                        ),
                    }
                    .at("ffan"));
                }
                let t = Tensor::<3>::from_data(
                    TensorData::new(feats.clone(), [1, x.n, c]),
                    &self.device,
                );
                let p = net
                    .probabilities(t, &x.graph)
                    .map_err(net_err("3DPickNet"))?
                    .into_data()
                    .convert::<f32>()
                    .try_into_vec::<f32>()
                    .map_err(output_err("3DPickNet"))?;
                for (t, v) in total.iter_mut().zip(p) {
                    *t += v;
                }
            }
            let count = nets.len() as f32;
            Ok(total.into_iter().map(|v| v / count).collect())
        };
        if x.copies.is_empty() {
            return forward(pick_features(&x.obs, &x.flow, x.layers.as_deref(), g.as_deref()));
        }
        // Copy particle k is particle perm[k]: its score goes back there.
        let mut total = vec![0.0f32; x.n];
        for c in &x.copies {
            let gs = g.as_deref().map(|g| c.symmetry.map_values(g));
            let p = forward(pick_features(&c.obs, &c.flow, c.layers.as_deref(), gs.as_deref()))?;
            for (v, &k) in p.iter().zip(&c.symmetry.perm) {
                total[k as usize] += v;
            }
        }
        let count = x.copies.len() as f32;
        Ok(total.into_iter().map(|v| v / count).collect())
    }

    /// Runs PickNet1, then PickNet2 on the Gaussian of PickNet1's argmax.
    pub fn scores(
        &mut self,
        positions: &[Point3<f32>],
        flow: &[Vector3<f32>],
        goal: &[Point3<f32>],
        mesh: &ClothMesh,
    ) -> Result<PickScores, TaskError> {
        let x = self.inputs(positions, flow, goal, mesh)?;
        self.scores_of(&x, positions)
    }

    fn scores_of(
        &self,
        x: &PickInputs,
        positions: &[Point3<f32>],
    ) -> Result<PickScores, TaskError> {
        let p1 = self.run(x, positions, None)?;
        let first = argmax(&p1);
        let p2 = self.run(x, positions, Some(first))?;
        let second = argmax(&p2);
        Ok(PickScores {
            first_probabilities: p1,
            first,
            second_probabilities: p2,
            second,
            output: self.net2.output(),
        })
    }

    /// The action the nets' scores ask for: one arm or two (PickNet2's arm score), the second
    /// at PickNet2's argmax or, with [`NetPicks::second_by_flow`], at the longest flow.
    fn action_of(
        &self,
        scores: &PickScores,
        positions: &[Point3<f32>],
        flow: &[Vector3<f32>],
        mesh: &ClothMesh,
    ) -> PickPlace {
        let second = match (scores.two_arms(self.min_second), self.second_by_flow) {
            (false, _) => None,
            (true, false) => Some(scores.second),
            (true, true) => {
                let len: Vec<f32> = flow.iter().map(|f| f.norm()).collect();
                let far = OracleFlowParams::default().min_pick_separation * towel_side(mesh);
                longest_flow_apart(positions, &len, scores.first, far)
            }
        };
        action_from_picks(positions, flow, scores.first, second, self.min_separation, self.min_flow)
    }
}

/// The `k` most probable particles that `keep` allows, best first (ties: the lower index),
/// each at least `apart` (m, xy) from the better ones: the nets' mass sits on a blob of
/// neighbours, and candidates one particle apart would all be simulated to much the same end.
fn top_k_apart(
    p: &[f32],
    k: usize,
    positions: &[Point3<f32>],
    apart: f32,
    keep: impl Fn(usize) -> bool,
) -> Vec<usize> {
    let mut order: Vec<usize> = (0..p.len()).filter(|&i| keep(i)).collect();
    order.sort_by(|&a, &b| p[b].total_cmp(&p[a]).then(a.cmp(&b)));
    let mut out: Vec<usize> = Vec::with_capacity(k);
    for i in order {
        if out.len() == k {
            break;
        }
        if out.iter().all(|&j| (positions[i].xy() - positions[j].xy()).norm() >= apart) {
            out.push(i);
        }
    }
    out
}

fn argmax(v: &[f32]) -> usize {
    v.iter()
        .enumerate()
        .fold((0, f32::NEG_INFINITY), |b, (k, &x)| if x > b.1 { (k, x) } else { b })
        .0
}

#[cfg(test)]
mod tests {
    use super::*;
    use clothcorr_nets::models::PickNet3dConfig;
    use clothcorr_nets::weights::save_model;

    #[test]
    fn an_ensemble_averages_its_members_and_refuses_members_that_do_not_fit() {
        let mesh = ClothMesh::grid(6, 6, 0.02).unwrap();
        let device = Device::default();
        let config = |channels| {
            PickNet3dConfig::picknet1().with_in_channels(channels).with_output(PickOutput::Softmax)
        };
        let net = |channels, seed| config(channels).init_seeded(&device, seed).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let base =
            [dir.path().join("picknet1.safetensors"), dir.path().join("picknet2.safetensors")];
        let m2 = member_paths(&base, 2);
        assert_eq!(m2[0], dir.path().join("picknet1_m2.safetensors"));
        let flat: Vec<Point3<f32>> = (0..36)
            .map(|k| Point3::new((k % 6) as f32 * 0.02, (k / 6) as f32 * 0.02, 0.0))
            .collect();
        let flow: Vec<Vector3<f32>> =
            (0..36).map(|k| Vector3::new(0.01 * (k % 5) as f32, 0.0, 0.0)).collect();
        let first =
            |mut p: NetPicks| p.scores(&flat, &flow, &flat, &mesh).unwrap().first_probabilities;
        // A missing member is an error naming the file.
        let mut picks = NetPicks::from_nets(net(6, 1), net(7, 2));
        let e = picks.add_member_files(m2.clone()).unwrap_err().to_string();
        assert!(e.contains("picknet1_m2"), "{e}");
        // Members are averaged.
        save_model(&net(6, 3), &config(6), &m2[0]).unwrap();
        save_model(&net(7, 4), &config(7), &m2[1]).unwrap();
        picks.add_member_files(m2.clone()).unwrap();
        let (a, b) = (
            first(NetPicks::from_nets(net(6, 1), net(7, 2))),
            first(NetPicks::from_nets(net(6, 3), net(7, 4))),
        );
        for ((m, a), b) in first(picks).iter().zip(&a).zip(&b) {
            assert!((m - 0.5 * (a + b)).abs() < 1e-7);
        }
        // A member that takes other inputs does not fit.
        save_model(&net(8, 3), &config(8), &m2[0]).unwrap();
        let mut picks = NetPicks::from_nets(net(6, 1), net(7, 2));
        assert!(picks.add_member_files(m2).is_err());
    }

    #[test]
    fn swapped_or_mixed_pick_net_files_are_refused_at_loading() {
        let device = Device::default();
        let config = |channels| PickNet3dConfig::picknet1().with_in_channels(channels);
        let dir = tempfile::tempdir().unwrap();
        let [p1, p2] = picknet_paths(dir.path());
        let save = |path: &Path, channels| {
            let net = config(channels).init_seeded(&device, 1).unwrap();
            save_model(&net, &config(channels), path).unwrap();
        };
        save(&p1, 6);
        save(&p2, 7);
        assert!(NetPicks::load(dir.path()).unwrap().is_some());
        // picknet1 ↔ picknet2.
        save(&p1, 7);
        save(&p2, 6);
        let e = NetPicks::load(dir.path()).err().unwrap().to_string();
        assert!(e.contains("picknet1.safetensors") && e.contains("7 input channels"), "{e}");
        // A plain PickNet1 with the PickNet2 of a goal-layer pair.
        save(&p1, 6);
        save(&p2, 9);
        let e = NetPicks::load(dir.path()).err().unwrap().to_string();
        assert!(e.contains("picknet2.safetensors") && e.contains("takes 7"), "{e}");
        save(&p1, 8);
        assert!(NetPicks::load(dir.path()).unwrap().is_some());
    }

    #[test]
    fn pick_scores_averaged_over_the_grid_symmetries_turn_with_the_towel() {
        let mesh = ClothMesh::grid(6, 6, 0.02).unwrap();
        let device = Device::default();
        let net = |channels, seed| {
            PickNet3dConfig::picknet1()
                .with_in_channels(channels)
                .with_output(PickOutput::Softmax)
                .init_seeded(&device, seed)
                .unwrap()
        };
        let flat: Vec<Point3<f32>> = (0..36)
            .map(|k| Point3::new((k % 6) as f32 * 0.02 + 0.1, (k / 6) as f32 * 0.02 - 0.3, 0.0))
            .collect();
        // Nothing about this flow is symmetric.
        let flow: Vec<Vector3<f32>> = (0..36)
            .map(|k| {
                Vector3::new(0.01 * (k % 5) as f32, 0.003 * (k % 7) as f32, 0.002 * (k % 3) as f32)
            })
            .collect();
        let goal: Vec<Point3<f32>> = flat.iter().zip(&flow).map(|(p, f)| p + f).collect();
        let centre = xy_centre(&flat);
        let turned = |picks: &mut NetPicks, t: &Symmetry| {
            picks
                .scores(
                    &t.map_cloud(&flat, centre),
                    &t.map_field(&flow),
                    &t.map_cloud(&goal, centre),
                    &mesh,
                )
                .unwrap()
        };
        let gap = |picks: &mut NetPicks| {
            let own = picks.scores(&flat, &flow, &goal, &mesh).unwrap();
            let (mut worst, mut firsts_agree) = (0.0f32, true);
            for t in symmetries_of(&mesh, Symmetries::Grid) {
                let s = turned(picks, &t);
                for (k, &p) in t.perm.iter().enumerate() {
                    worst = worst.max(
                        (s.first_probabilities[k] - own.first_probabilities[p as usize]).abs(),
                    );
                    firsts_agree &= s.first != k || own.first == p as usize;
                }
            }
            (worst, firsts_agree)
        };
        // One forward is not equivariant (so the check below can fail) ...
        let mut single = NetPicks::from_nets(net(6, 1), net(7, 2));
        let g = gap(&mut single).0;
        assert!(g > 1e-4, "{g}");
        // ... the average over the 8 copies is: each particle keeps its score however the
        // towel is turned or mirrored.
        let mut averaged = NetPicks::from_nets(net(6, 1), net(7, 2));
        averaged.symmetries = Some(Symmetries::Grid);
        let (worst, firsts_agree) = gap(&mut averaged);
        assert!(worst < 1e-6 && firsts_agree, "{worst}");
    }

    #[test]
    fn a_softmax_picknet2_asks_for_two_arms_by_its_mass_and_a_sigmoid_one_by_its_best() {
        let scores = |output, p2: Vec<f32>| PickScores {
            first_probabilities: vec![0.9, 0.0, 0.0],
            first: 0,
            second: argmax(&p2),
            second_probabilities: p2,
            output,
        };
        // Spread over particles: no one is likely, yet the mass says "a second arm".
        let spread = scores(PickOutput::Softmax, vec![0.0, 0.3, 0.3]);
        assert!((spread.arm_score() - 0.6).abs() < 1e-6);
        assert!(spread.two_arms(0.5) && !spread.two_arms(0.7));
        let sigmoid = scores(PickOutput::Sigmoid, vec![0.0, 0.3, 0.3]);
        assert!((sigmoid.arm_score() - 0.3).abs() < 1e-6);
        assert!(sigmoid.two_arms(0.2) && !sigmoid.two_arms(0.5));
    }
}
