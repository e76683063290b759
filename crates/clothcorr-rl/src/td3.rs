//! TD3 with HACMan's hybrid update over per-point actor and critic maps.
//!
//! - Critic target: `y = r + γ(1 − d) · Σ_j softmax(q'_j / T) · q'_j` over the pickable points
//!   `j` of the next observation, where `q'_j = min(Q1'_j, Q2'_j)` of the target critic at the
//!   target actor's motion `a'_j` plus clipped smoothing noise ([`hybrid_target`]).
//! - Critic loss: the squared error of both `Q_k(s, i, a)` at the taken point `i` and motion `a`.
//! - Actor loss (every `policy_delay` updates): `−Σ_i w_i · Q1(s, i, π(s)_i)` with
//!   `w = softmax(Q1 / T)` held constant (no gradient through the weights, as HACMan's
//!   location policy is not trained by the actor's loss), plus an optional behaviour-cloning
//!   term on demonstration transitions ([`Td3Config::bc_weight`]).
//! - Polyak averaging of both target networks by `τ` after each actor update.

use std::path::Path;

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::store::ModuleRecord;
use burn::tensor::activation::softmax;
use burn::tensor::{Device, Tensor, TensorData};
use clothcorr_nets::models::{ActorMap, CriticMap, HacMapConfig};
use clothcorr_policies::hac::{HacNets, HacObservation, batch_inputs};
use rand::distr::Distribution;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::RlError;

/// TD3's settings (HACMan's, but the learning rates and the behaviour-cloning weight).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Td3Config {
    /// Discount γ.
    pub gamma: f32,
    /// Polyak factor τ of the target networks.
    pub tau: f32,
    /// Temperature T of the softmax over points.
    pub temperature: f32,
    /// Standard deviation of the target policy's smoothing noise.
    pub policy_noise: f32,
    /// The smoothing noise is clipped to ±this.
    pub noise_clip: f32,
    /// One actor update (and target update) per this many critic updates.
    pub policy_delay: usize,
    /// Adam's learning rate for the actor.
    pub actor_lr: f64,
    /// Adam's learning rate for the critic.
    pub critic_lr: f64,
    /// Weight of the behaviour-cloning term `‖π(s)_i − a‖²` on demonstration transitions (0:
    /// none).
    pub bc_weight: f32,
}

impl Default for Td3Config {
    fn default() -> Self {
        Self {
            gamma: 0.9,
            tau: 0.005,
            temperature: 0.1,
            policy_noise: 0.2,
            noise_clip: 0.5,
            policy_delay: 2,
            actor_lr: 1e-4,
            critic_lr: 1e-4,
            bc_weight: 0.0,
        }
    }
}

impl Td3Config {
    /// Checks every value's range.
    pub fn validate(&self) -> Result<(), RlError> {
        let ok = (0.0..=1.0).contains(&self.gamma)
            && (0.0..=1.0).contains(&self.tau)
            && self.temperature > 0.0
            && self.policy_noise >= 0.0
            && self.noise_clip >= 0.0
            && self.policy_delay >= 1
            && self.actor_lr > 0.0
            && self.critic_lr > 0.0
            && self.bc_weight >= 0.0
            && self.temperature.is_finite()
            && self.bc_weight.is_finite();
        if ok {
            Ok(())
        } else {
            Err(RlError::Config(format!(
                "TD3 settings out of range: {self:?}; need γ and τ in [0, 1], T > 0, noise ≥ 0, \
                 policy_delay ≥ 1, positive learning rates and bc_weight ≥ 0"
            )))
        }
    }
}

/// `Σ_j softmax(q_j / T) · q_j` with `q_j = min(q1_j, q2_j)`: the value of the next state
/// under the location policy softmax(Q / T).
pub fn hybrid_value(q1: &[f32], q2: &[f32], temperature: f32) -> f32 {
    let q: Vec<f32> = q1.iter().zip(q2).map(|(a, b)| a.min(*b)).collect();
    let max = q.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    if !max.is_finite() {
        return 0.0;
    }
    let w: Vec<f32> = q.iter().map(|v| ((v - max) / temperature).exp()).collect();
    let z: f32 = w.iter().sum();
    q.iter().zip(&w).map(|(v, w)| v * w / z).sum()
}

/// The critic targets `y_b = r_b + γ(1 − d_b) · hybrid_value(q1'_b, q2'_b)`.
pub fn hybrid_target(
    q1_next: &[Vec<f32>],
    q2_next: &[Vec<f32>],
    rewards: &[f32],
    dones: &[bool],
    gamma: f32,
    temperature: f32,
) -> Vec<f32> {
    q1_next
        .iter()
        .zip(q2_next)
        .zip(rewards.iter().zip(dones))
        .map(|((q1, q2), (r, d))| {
            let v = if *d { 0.0 } else { hybrid_value(q1, q2, temperature) };
            r + gamma * v
        })
        .collect()
}

/// One stored transition.
#[derive(Debug, Clone, PartialEq)]
pub struct Transition {
    /// The observation the action was taken on.
    pub obs: HacObservation,
    /// The picked point.
    pub pick: usize,
    /// Its motion in [−1, 1]³.
    pub motion: [f32; 3],
    /// The reward.
    pub reward: f32,
    /// Whether the episode ended in a terminal state (not by its time limit).
    pub done: bool,
    /// The next observation.
    pub next: HacObservation,
    /// Whether a demonstration made it.
    pub demo: bool,
}

/// What one update measured.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct UpdateStats {
    /// The critic's loss (the sum of both heads' mean squared errors).
    pub critic_loss: f32,
    /// The actor's loss, when this update had an actor step.
    pub actor_loss: Option<f32>,
    /// Mean `Q1` of the taken actions.
    pub q_mean: f32,
    /// Mean critic target.
    pub target_mean: f32,
}

/// The TD3 agent: online and target actor and critic and their optimisers.
pub struct Td3 {
    /// The settings.
    pub config: Td3Config,
    /// The networks' configuration.
    pub nets: HacMapConfig,
    actor: ActorMap,
    critic: CriticMap,
    actor_target: ActorMap,
    critic_target: CriticMap,
    actor_optim: ModuleOptimizer,
    critic_optim: ModuleOptimizer,
    /// Critic updates done.
    pub updates: u64,
    device: Device,
    plain: Device,
}

struct Collect(Vec<Tensor<1>>);

impl ModuleVisitor for Collect {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let t = param.val();
        let n = t.shape().num_elements();
        self.0.push(t.reshape([n]));
    }
}

struct Polyak {
    online: std::vec::IntoIter<Tensor<1>>,
    tau: f32,
}

impl ModuleMapper for Polyak {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        match self.online.next() {
            Some(online) => {
                let tau = self.tau;
                param.map(|target| {
                    let shape = target.shape();
                    target * (1.0 - tau) + online.reshape(shape) * tau
                })
            }
            None => param,
        }
    }
}

fn polyak<M: Module>(target: M, online: &M, tau: f32) -> M {
    let mut collect = Collect(Vec::new());
    online.visit(&mut collect);
    target.map(&mut Polyak { online: collect.0.into_iter(), tau })
}

/// The behaviour-cloning term `Σ_k ‖π(s_k)_i − a_k‖² / |rows|` over the transitions `rows` of
/// `batch`, `i` the point each picked and `a` its motion; `actions` `[B, N, 3]` from the actor.
fn cloning_loss(
    actions: Tensor<3>,
    batch: &[&Transition],
    rows: &[usize],
    dev: &Device,
) -> Tensor<1> {
    let [b, n, _] = actions.dims();
    let mut want = vec![0.0f32; b * n * 3];
    let mut sel = vec![0.0f32; b * n * 3];
    for &k in rows {
        let base = (k * n + batch[k].pick.min(n - 1)) * 3;
        want[base..base + 3].copy_from_slice(&batch[k].motion.map(|v| v.clamp(-1.0, 1.0)));
        sel[base..base + 3].fill(1.0);
    }
    let want = Tensor::<3>::from_data(TensorData::new(want, [b, n, 3]), dev);
    let sel = Tensor::<3>::from_data(TensorData::new(sel, [b, n, 3]), dev);
    ((actions - want) * sel).powf_scalar(2.0).sum() / (rows.len() as f32)
}

fn read(t: Tensor<2>) -> Result<Vec<f32>, RlError> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .map_err(|e| RlError::Tensor(format!("{e:?}")))
}

fn net(what: &'static str) -> impl Fn(clothcorr_nets::NetsError) -> RlError {
    move |source| RlError::Net { what, source }
}

/// File names of a checkpoint's networks and optimisers inside its folder.
const FILES: [&str; 6] = [
    "actor.bpk",
    "critic.bpk",
    "actor_target.bpk",
    "critic_target.bpk",
    "actor_optim.bpk",
    "critic_optim.bpk",
];

impl Td3 {
    /// A fresh agent, its networks drawn from `seed`; the targets start as copies.
    pub fn new(config: Td3Config, nets: HacMapConfig, seed: u64) -> Result<Self, RlError> {
        config.validate()?;
        let device = Device::default().autodiff();
        let actor = nets.init_actor_seeded(&device, seed).map_err(net("ActorMap"))?;
        let critic =
            nets.init_critic_seeded(&device, seed.wrapping_add(1)).map_err(net("CriticMap"))?;
        Ok(Self {
            actor_target: actor.valid(),
            critic_target: critic.valid(),
            actor,
            critic,
            actor_optim: AdamConfig::new().init(),
            critic_optim: AdamConfig::new().init(),
            config,
            nets,
            updates: 0,
            device,
            plain: Device::default(),
        })
    }

    /// The online networks for acting (inference device).
    pub fn nets(&self) -> HacNets {
        HacNets {
            actor: self.actor.valid(),
            critic: self.critic.valid(),
            config: self.nets.clone(),
        }
    }

    /// One update on `batch`; `seed` draws the smoothing noise and the backbone's sampling.
    pub fn update(&mut self, batch: &[&Transition], seed: u64) -> Result<UpdateStats, RlError> {
        if batch.is_empty() {
            return Err(RlError::Config("an update needs a non-empty batch".into()));
        }
        let c = &self.config;
        let b = batch.len();
        let obs: Vec<&HacObservation> = batch.iter().map(|t| &t.obs).collect();
        let next: Vec<&HacObservation> = batch.iter().map(|t| &t.next).collect();
        let n = obs[0].len();
        let nn = next[0].len();
        // Target: plain device, no gradient.
        let (nf, np, nidx) = batch_inputs(&self.nets, &next, seed, &self.plain)?;
        let a_next =
            self.actor_target.forward(nf.clone(), np.clone(), &nidx).map_err(net("ActorMap"))?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x9e37_79b9_7f4a_7c15);
        let normal = rand_distr_normal(c.policy_noise);
        let noise: Vec<f32> = (0..b * nn * 3)
            .map(|_| normal.sample(&mut rng).clamp(-c.noise_clip, c.noise_clip))
            .collect();
        let a_next = (a_next
            + Tensor::<3>::from_data(TensorData::new(noise, [b, nn, 3]), &self.plain))
        .clamp(-1.0, 1.0);
        let (q1n, q2n) =
            self.critic_target.forward(nf, np, a_next, &nidx).map_err(net("CriticMap"))?;
        let (q1n, q2n) = (read(q1n)?, read(q2n)?);
        let pick_rows = |v: &[f32]| -> Vec<Vec<f32>> {
            v.chunks_exact(nn).zip(&next).map(|(row, o)| row[..o.pickable].to_vec()).collect()
        };
        let rewards: Vec<f32> = batch.iter().map(|t| t.reward).collect();
        let dones: Vec<bool> = batch.iter().map(|t| t.done).collect();
        let y = hybrid_target(
            &pick_rows(&q1n),
            &pick_rows(&q2n),
            &rewards,
            &dones,
            c.gamma,
            c.temperature,
        );
        let target_mean = y.iter().sum::<f32>() / b as f32;

        // Critic.
        let (f, p, idx) = batch_inputs(&self.nets, &obs, seed.wrapping_add(1), &self.device)?;
        let mut taken = vec![0.0f32; b * n * 3];
        let mut onehot = vec![0.0f32; b * n];
        for (k, t) in batch.iter().enumerate() {
            if t.pick >= t.obs.pickable {
                return Err(RlError::Config(format!(
                    "a transition picks point {} of {} pickable ones",
                    t.pick, t.obs.pickable
                )));
            }
            let base = (k * n + t.pick) * 3;
            taken[base..base + 3].copy_from_slice(&t.motion.map(|v| v.clamp(-1.0, 1.0)));
            onehot[k * n + t.pick] = 1.0;
        }
        let dev = &self.device;
        let taken = Tensor::<3>::from_data(TensorData::new(taken, [b, n, 3]), dev);
        let onehot = Tensor::<2>::from_data(TensorData::new(onehot, [b, n]), dev);
        let y_t = Tensor::<2>::from_data(TensorData::new(y, [b, 1]), dev);
        let (q1, q2) =
            self.critic.forward(f.clone(), p.clone(), taken, &idx).map_err(net("CriticMap"))?;
        let q1 = (q1 * onehot.clone()).sum_dim(1);
        let q2 = (q2 * onehot.clone()).sum_dim(1);
        let q_mean = read(q1.clone())?.iter().sum::<f32>() / b as f32;
        let critic_loss =
            (q1 - y_t.clone()).powf_scalar(2.0).mean() + (q2 - y_t).powf_scalar(2.0).mean();
        let critic_value = read(critic_loss.clone().reshape([1, 1]))?[0];
        if !critic_value.is_finite() {
            return Err(RlError::Diverged {
                what: "critic loss",
                value: critic_value,
                update: self.updates,
            });
        }
        let grads = GradientsParams::from_grads(critic_loss.backward(), &self.critic);
        self.critic = self.critic_optim.step(c.critic_lr, self.critic.clone(), grads);
        self.updates += 1;

        // Actor, delayed.
        let mut actor_loss = None;
        if self.updates.is_multiple_of(c.policy_delay as u64) {
            let a = self.actor.forward(f.clone(), p.clone(), &idx).map_err(net("ActorMap"))?;
            let (q1, _) = self.critic.forward(f, p, a.clone(), &idx).map_err(net("CriticMap"))?;
            let mut mask = vec![0.0f32; b * n];
            for (k, o) in obs.iter().enumerate() {
                for j in o.pickable..n {
                    mask[k * n + j] = -1e9;
                }
            }
            let mask = Tensor::<2>::from_data(TensorData::new(mask, [b, n]), dev);
            let w = softmax((q1.clone().detach() + mask) / c.temperature, 1);
            let mut loss = -(w * q1).sum_dim(1).mean();
            let demos: Vec<usize> = (0..b).filter(|&k| batch[k].demo).collect();
            if c.bc_weight > 0.0 && !demos.is_empty() {
                let bc = cloning_loss(a, batch, &demos, dev);
                loss = loss + bc * c.bc_weight;
            }
            let value = read(loss.clone().reshape([1, 1]))?[0];
            if !value.is_finite() {
                return Err(RlError::Diverged { what: "actor loss", value, update: self.updates });
            }
            let grads = GradientsParams::from_grads(loss.backward(), &self.actor);
            self.actor = self.actor_optim.step(c.actor_lr, self.actor.clone(), grads);
            actor_loss = Some(value);
            let tau = c.tau;
            self.actor_target = polyak(self.actor_target.clone(), &self.actor.valid(), tau);
            self.critic_target = polyak(self.critic_target.clone(), &self.critic.valid(), tau);
        }
        Ok(UpdateStats { critic_loss: critic_value, actor_loss, q_mean, target_mean })
    }

    /// Behaviour cloning of the actor alone on demonstration transitions: `‖π(s)_i − a‖²` at
    /// the demonstrated point (a warm start before TD3).
    pub fn clone_step(&mut self, batch: &[&Transition], seed: u64) -> Result<f32, RlError> {
        if batch.is_empty() {
            return Err(RlError::Config("behaviour cloning needs a non-empty batch".into()));
        }
        let obs: Vec<&HacObservation> = batch.iter().map(|t| &t.obs).collect();
        let (f, p, idx) = batch_inputs(&self.nets, &obs, seed, &self.device)?;
        let a = self.actor.forward(f, p, &idx).map_err(net("ActorMap"))?;
        let all: Vec<usize> = (0..batch.len()).collect();
        let loss = cloning_loss(a, batch, &all, &self.device);
        let value = read(loss.clone().reshape([1, 1]))?[0];
        let grads = GradientsParams::from_grads(loss.backward(), &self.actor);
        self.actor = self.actor_optim.step(self.config.actor_lr, self.actor.clone(), grads);
        self.actor_target = self.actor.valid();
        Ok(value)
    }

    /// Writes the four networks and both optimisers' states into `dir` (burnpack files, which
    /// keep the parameter ids the optimiser states are keyed by, so that a resume continues
    /// with the same Adam moments).
    pub fn save(&self, dir: &Path) -> Result<(), RlError> {
        std::fs::create_dir_all(dir).map_err(|e| RlError::io(dir, e))?;
        let rec = |r: Result<(), burn::store::RecordError>, name: &str| {
            r.map_err(|e| RlError::Record { path: dir.join(name), problem: format!("{e:?}") })
        };
        rec(self.actor.clone().into_record().save(dir.join(FILES[0])), FILES[0])?;
        rec(self.critic.clone().into_record().save(dir.join(FILES[1])), FILES[1])?;
        rec(self.actor_target.clone().into_record().save(dir.join(FILES[2])), FILES[2])?;
        rec(self.critic_target.clone().into_record().save(dir.join(FILES[3])), FILES[3])?;
        rec(self.actor_optim.save(dir.join(FILES[4])), FILES[4])?;
        rec(self.critic_optim.save(dir.join(FILES[5])), FILES[5])?;
        Ok(())
    }

    /// Loads what [`Self::save`] wrote into an agent of `config` and `nets`.
    pub fn load(
        dir: &Path,
        config: Td3Config,
        nets: HacMapConfig,
        updates: u64,
    ) -> Result<Self, RlError> {
        let mut agent = Self::new(config, nets, 0)?;
        let record = |name: &str| {
            ModuleRecord::load(dir.join(name))
                .map_err(|e| RlError::Record { path: dir.join(name), problem: format!("{e:?}") })
        };
        let bad = |name: &str| {
            let path = dir.join(name);
            move |e: burn::store::RecordError| RlError::Record { path, problem: format!("{e:?}") }
        };
        agent.actor =
            agent.actor.clone().try_load_record(record(FILES[0])?).map_err(bad(FILES[0]))?;
        agent.critic =
            agent.critic.clone().try_load_record(record(FILES[1])?).map_err(bad(FILES[1]))?;
        agent.actor_target =
            agent.actor_target.clone().try_load_record(record(FILES[2])?).map_err(bad(FILES[2]))?;
        agent.critic_target = agent
            .critic_target
            .clone()
            .try_load_record(record(FILES[3])?)
            .map_err(bad(FILES[3]))?;
        agent.actor_optim =
            AdamConfig::new().init().load(dir.join(FILES[4])).map_err(bad(FILES[4]))?;
        agent.critic_optim =
            AdamConfig::new().init().load(dir.join(FILES[5])).map_err(bad(FILES[5]))?;
        agent.updates = updates;
        Ok(agent)
    }

    /// The autodiff device it trains on.
    pub fn device(&self) -> &Device {
        &self.device
    }
}

/// A normal distribution of standard deviation `std` (0: always 0).
fn rand_distr_normal(std: f32) -> Normal {
    Normal { std }
}

/// Box–Muller normal samples (rand 0.9 without rand_distr).
struct Normal {
    std: f32,
}

impl Distribution<f32> for Normal {
    fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> f32 {
        let u1: f32 = rng.random::<f32>().max(f32::MIN_POSITIVE);
        let u2: f32 = rng.random();
        self.std * (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
    }
}

/// A normal sample of standard deviation `std` from `rng` (exploration noise).
pub fn normal_sample(rng: &mut impl Rng, std: f32) -> f32 {
    Normal { std }.sample(rng)
}
