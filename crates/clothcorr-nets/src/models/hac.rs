//! HAC-Cloth's per-point actor and critic maps (thesis §5.2.2, on HACMan) and the PointNet++
//! segmentation backbone they share the design of.

use burn::config::Config;
use burn::module::Module;
use burn::tensor::activation::tanh;
use burn::tensor::{Device, Tensor};
use nalgebra::Point3;

use super::common::{check_cloud, init_seeded};
use crate::error::{NetsError, Result};
use crate::layers::{
    FeaturePropagation, FeaturePropagationConfig, InterpolationIndex, Mlp, MlpConfig, MlpNorm,
    NeighbourIndex, SetAbstraction, SetAbstractionConfig, SetAbstractionIndex,
};
use crate::weights::SavedModel;

/// Configuration of a [`PointNet2Segmentation`] (PyG's / HACMan's segmentation example).
#[derive(Config, Debug, PartialEq)]
pub struct PointNet2Config {
    /// Feature channels per input point (6 for `[xyz, flow]`).
    #[config(default = 6)]
    pub in_channels: usize,
    /// Fraction of the points kept by each set abstraction (farthest point sampling).
    #[config(default = "[0.2, 0.25]")]
    pub ratios: [f32; 2],
    /// Ball-query radius of each set abstraction, metres.
    #[config(default = "[0.2, 0.4]")]
    pub radii: [f32; 2],
    /// Points per ball-query group.
    #[config(default = 64)]
    pub group_size: usize,
    /// Features (not positions) are multiplied by this before the first layer, and relative
    /// positions inside the set abstractions too, so that metres become values of order one.
    #[config(default = 10.0)]
    pub input_scale: f32,
    /// Every hidden and output width of the MLPs is divided by this (1: HACMan's sizes). On two
    /// CPU cores the full-size update is the training budget's limit, so HAC-Cloth's shipped
    /// policies use a narrower backbone.
    #[config(default = 1)]
    pub width_divisor: usize,
    /// Batch norm in the MLPs (HACMan's, PyG's). HAC-Cloth's trainer goes without: a target
    /// network's running statistics are not parameters Polyak averaging reaches, and small
    /// replay batches make batch statistics noisy.
    #[config(default = true)]
    pub batch_norm: bool,
}

impl PointNet2Config {
    /// Per-point output channels (the last feature propagation's width): 128 / `width_divisor`.
    pub fn out_channels(&self) -> usize {
        self.width(128)
    }

    fn width(&self, full: usize) -> usize {
        (full / self.width_divisor.max(1)).max(1)
    }

    /// Builds the backbone: SA `[C+3, 64, 64, 128]`, SA `[131, 128, 128, 256]`, global SA
    /// `[259, 256, 512, 1024]`, FP `[1280, 256, 256]`, FP `[384, 256, 128]`, FP
    /// `[128 + C, 128, 128, 128]`, every width but `C` and the 3 of the positions divided by
    /// `width_divisor`.
    pub fn init(&self, device: &Device) -> Result<PointNet2Segmentation> {
        let c = self.in_channels;
        let w = |full: usize| self.width(full);
        let ok_ratio = self.ratios.iter().all(|r| *r > 0.0 && *r <= 1.0);
        let ok_radius = self.radii.iter().all(|r| r.is_finite() && *r > 0.0);
        if c == 0
            || !ok_ratio
            || !ok_radius
            || self.group_size == 0
            || !self.input_scale.is_normal()
            || self.width_divisor == 0
            || self.width_divisor > 64
        {
            return Err(NetsError::Config {
                model: "PointNet2Segmentation",
                reason: format!(
                    "need in_channels > 0, ratios in (0, 1], positive radii, group_size > 0, a \
                     normal input scale and width_divisor in 1..=64, got {self:?}"
                ),
            });
        }
        let norm = if self.batch_norm { MlpNorm::Batch } else { MlpNorm::None };
        let sa =
            |channels: Vec<usize>| SetAbstractionConfig::new(channels).with_norm(norm).init(device);
        let fp = |channels: Vec<usize>| {
            FeaturePropagationConfig::new(channels).with_norm(norm).init(device)
        };
        Ok(PointNet2Segmentation {
            sa1: sa(vec![c + 3, w(64), w(64), w(128)])?,
            sa2: sa(vec![w(128) + 3, w(128), w(128), w(256)])?,
            sa3: sa(vec![w(256) + 3, w(256), w(512), w(1024)])?,
            fp3: fp(vec![w(1024) + w(256), w(256), w(256)])?,
            fp2: fp(vec![w(256) + w(128), w(256), w(128)])?,
            fp1: fp(vec![w(128) + c, w(128), w(128), self.out_channels()])?,
            in_channels: c,
            out_channels: self.out_channels(),
            input_scale: self.input_scale,
        })
    }

    /// Builds the sampling, grouping and interpolation indices of a batch of clouds (each with
    /// the same number of points) for this backbone; farthest point sampling starts from a point
    /// drawn from `seed`.
    pub fn index(
        &self,
        clouds: &[Vec<Point3<f32>>],
        seed: u64,
        device: &Device,
    ) -> Result<PointNet2Index> {
        let batch = clouds.len();
        let n0 = clouds.first().map_or(0, Vec::len);
        if n0 == 0 || clouds.iter().any(|c| c.len() != n0) {
            return Err(NetsError::Shape {
                what: "PointNet++ clouds".into(),
                expected: "one or more clouds, all with the same non-zero number of points".into(),
                got: clouds.iter().map(Vec::len).collect(),
            });
        }
        let keep = |n: usize, ratio: f32| ((n as f32 * ratio).ceil() as usize).clamp(1, n);
        let n1 = keep(n0, self.ratios[0]);
        let n2 = keep(n1, self.ratios[1]);
        let k = self.group_size;
        let (mut c1, mut g1, mut c2, mut g2) = (vec![], vec![], vec![], vec![]);
        let (mut i2, mut w2, mut i1, mut w1) = (vec![], vec![], vec![], vec![]);
        for (b, cloud) in clouds.iter().enumerate() {
            let s1 = clothcorr_geom::farthest_point_sampling(cloud, n1, seed)?;
            let p1: Vec<Point3<f32>> = s1.iter().map(|&i| cloud[i]).collect();
            let q1 = clothcorr_geom::ball_query(cloud, &p1, self.radii[0], k)?;
            c1.extend(s1.iter().map(|i| i + b * n0));
            g1.extend(q1.neighbours.as_flat().iter().map(|i| i + b * n0));
            let s2 = clothcorr_geom::farthest_point_sampling(&p1, n2, seed)?;
            let p2: Vec<Point3<f32>> = s2.iter().map(|&i| p1[i]).collect();
            let q2 = clothcorr_geom::ball_query(&p1, &p2, self.radii[1], k)?;
            c2.extend(s2.iter().map(|i| i + b * n1));
            g2.extend(q2.neighbours.as_flat().iter().map(|i| i + b * n1));
            let k2 = 3.min(n2);
            let interp2 = clothcorr_geom::interpolation_weights(&p2, &p1, k2)?;
            i2.extend(interp2.neighbours.as_flat().iter().map(|i| i + b * n2));
            w2.extend_from_slice(&interp2.weights);
            let k1 = 3.min(n1);
            let interp1 = clothcorr_geom::interpolation_weights(&p1, cloud, k1)?;
            i1.extend(interp1.neighbours.as_flat().iter().map(|i| i + b * n1));
            w1.extend_from_slice(&interp1.weights);
        }
        let sa1 = SetAbstractionIndex::new(
            &c1,
            NeighbourIndex::new(&g1, k, batch * n0, device)?,
            device,
        )?;
        let sa2 = SetAbstractionIndex::new(
            &c2,
            NeighbourIndex::new(&g2, k, batch * n1, device)?,
            device,
        )?;
        Ok(PointNet2Index {
            batch,
            points: n0,
            sa1,
            sa2,
            sa3: SetAbstractionIndex::global(batch, n2, device)?,
            fp3: InterpolationIndex::broadcast(batch, n2, device)?,
            fp2: InterpolationIndex::new(
                NeighbourIndex::new(&i2, 3.min(n2), batch * n2, device)?,
                &w2,
                device,
            )?,
            fp1: InterpolationIndex::new(
                NeighbourIndex::new(&i1, 3.min(n1), batch * n1, device)?,
                &w1,
                device,
            )?,
        })
    }
}

/// The index structures of one batch for a [`PointNet2Segmentation`], built once on the host
/// ([`PointNet2Config::index`]) and reusable by the actor and the critic.
#[derive(Debug, Clone)]
pub struct PointNet2Index {
    batch: usize,
    points: usize,
    sa1: SetAbstractionIndex,
    sa2: SetAbstractionIndex,
    sa3: SetAbstractionIndex,
    fp3: InterpolationIndex,
    fp2: InterpolationIndex,
    fp1: InterpolationIndex,
}

impl PointNet2Index {
    /// Batch size and points per cloud it was built for.
    pub fn dims(&self) -> [usize; 2] {
        [self.batch, self.points]
    }
}

/// PointNet++ segmentation backbone: two set abstractions (FPS + ball query + shared MLP + max),
/// a global one, and three feature propagations (3-NN inverse squared distance interpolation +
/// MLP, with skip links) back to a 128-wide feature per input point.
///
/// Input: features `[B, N, C]`, positions `[B, N, 3]` (metres), the batch's index; output
/// `[B, N, 128 / width_divisor]`.
#[derive(Module, Debug)]
pub struct PointNet2Segmentation {
    /// First set abstraction.
    pub sa1: SetAbstraction,
    /// Second set abstraction.
    pub sa2: SetAbstraction,
    /// Global set abstraction.
    pub sa3: SetAbstraction,
    /// Global → level-2 propagation.
    pub fp3: FeaturePropagation,
    /// Level-2 → level-1 propagation.
    pub fp2: FeaturePropagation,
    /// Level-1 → input-point propagation.
    pub fp1: FeaturePropagation,
    in_channels: usize,
    out_channels: usize,
    input_scale: f32,
}

impl PointNet2Segmentation {
    /// Per-point features `[B, N, out_channels]`.
    pub fn forward(
        &self,
        features: Tensor<3>,
        positions: Tensor<3>,
        index: &PointNet2Index,
    ) -> Result<Tensor<3>> {
        let [b, n] = check_cloud("PointNet++ features", &features, self.in_channels)?;
        let dims = check_cloud("PointNet++ positions", &positions, 3)?;
        if [b, n] != dims || [b, n] != index.dims() {
            return Err(NetsError::Shape {
                what: "PointNet++ positions / index".into(),
                expected: format!("[{b}, {n}, 3] positions and an index built for them"),
                got: vec![dims[0], dims[1], index.batch, index.points],
            });
        }
        let x0: Tensor<2> = features.reshape([b * n, self.in_channels]) * self.input_scale;
        let p0: Tensor<2> = positions.reshape([b * n, 3]) * self.input_scale;
        let (x1, p1) = self.sa1.forward(Some(x0.clone()), p0, &index.sa1)?;
        let (x2, p2) = self.sa2.forward(Some(x1.clone()), p1, &index.sa2)?;
        let (x3, _) = self.sa3.forward(Some(x2.clone()), p2, &index.sa3)?;
        let f2 = self.fp3.forward(x3, Some(x2), &index.fp3)?;
        let f1 = self.fp2.forward(f2, Some(x1), &index.fp2)?;
        let f0 = self.fp1.forward(f1, Some(x0), &index.fp1)?;
        Ok(f0.reshape([b, n, self.out_channels]))
    }
}

/// Configuration of an [`ActorMap`] and a [`CriticMap`].
#[derive(Config, Debug, PartialEq)]
pub struct HacMapConfig {
    /// The backbone.
    #[config(default = "PointNet2Config::new()")]
    pub backbone: PointNet2Config,
    /// Hidden widths of the per-point heads (actor: features → hidden → 3; each critic:
    /// features + 3 → hidden → 1), before the backbone's `width_divisor` divides them.
    #[config(default = "vec![128, 128, 128]")]
    pub head_hidden: Vec<usize>,
}

impl HacMapConfig {
    fn head(&self, d_in: usize, d_out: usize, device: &Device) -> Result<Mlp> {
        let mut widths = vec![d_in];
        let divisor = self.backbone.width_divisor.max(1);
        widths.extend(self.head_hidden.iter().map(|w| (w / divisor).max(1)));
        widths.push(d_out);
        Ok(MlpConfig::new(widths).with_norm(MlpNorm::None).init(device)?)
    }

    /// Builds the actor.
    pub fn init_actor(&self, device: &Device) -> Result<ActorMap> {
        Ok(ActorMap {
            backbone: self.backbone.init(device)?,
            head: self.head(self.backbone.out_channels(), 3, device)?,
        })
    }

    /// Builds the critic.
    pub fn init_critic(&self, device: &Device) -> Result<CriticMap> {
        let d = self.backbone.out_channels() + 3;
        Ok(CriticMap {
            backbone: self.backbone.init(device)?,
            q1: self.head(d, 1, device)?,
            q2: self.head(d, 1, device)?,
        })
    }

    /// [`Self::init_actor`] with the weights drawn from `seed`.
    pub fn init_actor_seeded(&self, device: &Device, seed: u64) -> Result<ActorMap> {
        init_seeded(device, seed, |device| self.init_actor(device))
    }

    /// [`Self::init_critic`] with the weights drawn from `seed`.
    pub fn init_critic_seeded(&self, device: &Device, seed: u64) -> Result<CriticMap> {
        init_seeded(device, seed, |device| self.init_critic(device))
    }
}

/// HAC-Cloth's actor: a 3D action in `[-1, 1]³` per point,
/// `tanh(MLP(PointNet2(features)))`, `[B, N, 3]`.
#[derive(Module, Debug)]
pub struct ActorMap {
    /// Per-point features.
    pub backbone: PointNet2Segmentation,
    /// Per-point action head.
    pub head: Mlp,
}

impl ActorMap {
    /// Per-point actions `[B, N, 3]` in `[-1, 1]`.
    pub fn forward(
        &self,
        features: Tensor<3>,
        positions: Tensor<3>,
        index: &PointNet2Index,
    ) -> Result<Tensor<3>> {
        let h = self.backbone.forward(features, positions, index)?;
        Ok(tanh(self.head.forward(h)?))
    }
}

/// HAC-Cloth's twin critic: per point, `Q_k(feature_i, a_i)` for k = 1, 2 with one shared
/// backbone, `[B, N]` each.
#[derive(Module, Debug)]
pub struct CriticMap {
    /// Per-point features.
    pub backbone: PointNet2Segmentation,
    /// First Q head.
    pub q1: Mlp,
    /// Second Q head.
    pub q2: Mlp,
}

impl CriticMap {
    /// Twin per-point values `(Q1, Q2)`, each `[B, N]`, of taking action `actions[b, i]`
    /// `[B, N, 3]` at point `i`.
    pub fn forward(
        &self,
        features: Tensor<3>,
        positions: Tensor<3>,
        actions: Tensor<3>,
        index: &PointNet2Index,
    ) -> Result<(Tensor<2>, Tensor<2>)> {
        let [b, n] = index.dims();
        let dims = check_cloud("CriticMap actions", &actions, 3)?;
        if dims != [b, n] {
            return Err(NetsError::Shape {
                what: "CriticMap actions".into(),
                expected: format!("[{b}, {n}, 3], one action per point"),
                got: vec![dims[0], dims[1], 3],
            });
        }
        let h = self.backbone.forward(features, positions, index)?;
        let input = Tensor::cat(vec![h, actions], 2);
        let q1 = self.q1.forward(input.clone())?.reshape([b, n]);
        let q2 = self.q2.forward(input)?.reshape([b, n]);
        Ok((q1, q2))
    }
}

impl SavedModel for ActorMap {
    type Config = HacMapConfig;
    const KIND: &'static str = "ActorMap";
    fn from_config(config: &Self::Config, device: &Device) -> Result<Self> {
        config.init_actor(device)
    }
}

impl SavedModel for CriticMap {
    type Config = HacMapConfig;
    const KIND: &'static str = "CriticMap";
    fn from_config(config: &Self::Config, device: &Device) -> Result<Self> {
        config.init_critic(device)
    }
}
