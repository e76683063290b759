//! `clothcorr train hac`: HAC-Cloth's training loop over a [`VecEnv`], with demonstrations,
//! behaviour cloning, TD3 updates, validation episodes, checkpoints and learning curves.
//!
//! The run advances in **rounds**: every environment is reset (environment `k` of round `r`
//! with a seed of `(seed, r, k)`) and acts `horizon` times. The first `demo_rounds` rounds act
//! by the demonstrator (`oracle-flow`'s first arm, turned into the hybrid action: the observed
//! point nearest its pick and the motion to its place; **privileged**: it reads the full
//! state), later ones by the policy with exploration. Once the buffer holds `learning_starts`
//! transitions, each vector step is followed by `updates_per_step` TD3 updates. A checkpoint
//! (networks, optimisers, replay buffer, state) is written every `checkpoint_every` rounds at a
//! round's end; since every random draw is a function of the seed and the counters, a resumed
//! run continues with the bits an uninterrupted one would have.

use std::path::{Path, PathBuf};
use std::time::Instant;

use clothcorr_nets::models::HacMapConfig;
use clothcorr_nets::weights::save_model;
use clothcorr_policies::OracleFlow;
use clothcorr_policies::ffan::towel_side;
use clothcorr_policies::hac::{
    ActionMap, HacInput, HacObservation, HacObserver, HacTask, hac_paths,
};
use clothcorr_sim::PickPlace;
use clothcorr_tasks::EpisodeMetrics;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::RlError;
use crate::curves::{CurveRow, write_curves};
use crate::env::{EnvConfig, VecEnv};
use crate::replay::ReplayBuffer;
use crate::td3::{Td3, Td3Config, Transition, normal_sample};

/// Everything a run is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HacTrainConfig {
    /// `fold` or `smooth`.
    pub task: HacTask,
    /// The goal input.
    pub input: HacInput,
    /// Observed points per observation.
    pub points: usize,
    /// Environments stepped together.
    pub envs: usize,
    /// The episodes.
    pub env: EnvConfig,
    /// Rounds to run to.
    pub rounds: usize,
    /// Rounds acted by the demonstrator first.
    pub demo_rounds: usize,
    /// Behaviour-cloning steps of the actor on the demonstrations, once they are in.
    pub bc_updates: usize,
    /// No TD3 update until the buffer holds this many transitions.
    pub learning_starts: usize,
    /// TD3 updates after each vector step.
    pub updates_per_step: usize,
    /// Transitions per update.
    pub batch: usize,
    /// The replay buffer's capacity.
    pub replay_capacity: usize,
    /// Probability of a uniformly drawn pick point while exploring.
    pub uniform_pick: f32,
    /// Standard deviation of the Gaussian noise on the actor's motion while exploring.
    pub motion_noise: f32,
    /// Validation every this many rounds (0: never).
    pub eval_every: usize,
    /// Greedy validation episodes (their seeds are outside the training seeds).
    pub eval_episodes: usize,
    /// A checkpoint every this many rounds.
    pub checkpoint_every: usize,
    /// The seed of everything.
    pub seed: u64,
    /// TD3's settings.
    pub td3: Td3Config,
    /// The networks.
    pub nets: HacMapConfig,
    /// CorrNet's weights for the `estimated` input.
    pub corrnet: Option<PathBuf>,
    /// Not a setting: the stop request the loop checks before each round and each vector
    /// step ([`clothcorr_io::Cancel`]); once set, the round under way is abandoned and the run
    /// returns [`RlError::Cancelled`], its files those of the last checkpoint. Never stored,
    /// and equal to every other, so it does not bar a resume.
    #[serde(skip)]
    pub cancel: clothcorr_io::Cancel,
}

impl Default for HacTrainConfig {
    fn default() -> Self {
        Self {
            task: HacTask::Fold,
            input: HacInput::Gt,
            points: clothcorr_policies::hac::OBSERVED_POINTS,
            envs: 4,
            env: EnvConfig::default(),
            rounds: 200,
            demo_rounds: 25,
            bc_updates: 200,
            learning_starts: 64,
            updates_per_step: 2,
            batch: 16,
            replay_capacity: 4000,
            uniform_pick: 0.1,
            motion_noise: 0.1,
            eval_every: 10,
            eval_episodes: 8,
            checkpoint_every: 5,
            seed: 0,
            td3: Td3Config { bc_weight: 1.0, ..Td3Config::default() },
            nets: HacMapConfig::new().with_backbone(
                clothcorr_nets::models::PointNet2Config::new().with_batch_norm(false),
            ),
            corrnet: None,
            cancel: clothcorr_io::Cancel::never(),
        }
    }
}

impl HacTrainConfig {
    fn validate(&self) -> Result<(), RlError> {
        self.td3.validate()?;
        let ok = self.points > 0
            && self.envs > 0
            && self.batch > 0
            && self.replay_capacity > 0
            && self.checkpoint_every > 0
            && (0.0..=1.0).contains(&self.uniform_pick)
            && self.motion_noise >= 0.0
            && self.env.task == self.task;
        if !ok {
            return Err(RlError::Config(format!(
                "hac settings out of range: points, envs, batch, replay capacity and \
                 checkpoint_every must be above 0, uniform_pick in [0, 1], motion_noise ≥ 0, \
                 and the environment's task the run's; got {self:?}"
            )));
        }
        if self.nets.backbone.in_channels != self.input.channels() {
            return Err(RlError::Config(format!(
                "the `{}` input has {} channels per point but the networks are configured for {}",
                self.input.name(),
                self.input.channels(),
                self.nets.backbone.in_channels
            )));
        }
        if self.input == HacInput::None && self.task == HacTask::Fold {
            return Err(RlError::Config(
                "folding needs a goal input: `none` is for smoothing, whose goal is fixed".into(),
            ));
        }
        Ok(())
    }
}

/// A run's progress, saved as `state.json` in its checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct HacTrainState {
    /// The settings (a resume with other settings, but `rounds`, is refused).
    pub config: HacTrainConfig,
    /// Rounds done.
    pub rounds: usize,
    /// Environment steps done (transitions collected).
    pub env_steps: u64,
    /// TD3 updates done.
    pub updates: u64,
    /// Whether behaviour cloning has run.
    pub cloned: bool,
    /// Seconds of training so far, across resumes.
    pub seconds: f64,
    /// The learning curve.
    pub curve: Vec<CurveRow>,
}

/// What the loop reports after each round.
pub struct RoundReport<'a> {
    /// Rounds done.
    pub rounds: usize,
    /// Rounds the run goes to.
    pub total: usize,
    /// The round's row.
    pub row: &'a CurveRow,
}

/// The files of a run in `out`: the checkpoint folder and the shipped actor and critic.
pub struct RunFiles {
    /// The checkpoint (networks, optimisers, `replay.npz`, `state.json`).
    pub checkpoint: PathBuf,
    /// The actor and the critic as safetensors (what `--policy hac-…` loads).
    pub weights: [PathBuf; 2],
    /// `hac_curve.csv`.
    pub csv: PathBuf,
    /// `hac_curve.png`.
    pub png: PathBuf,
}

impl RunFiles {
    /// The files of a run of `config` in `out`.
    pub fn new(out: &Path, config: &HacTrainConfig) -> Self {
        let stem = format!("hac_{}_{}", config.task.name(), config.input.name().replace('-', "_"));
        Self {
            checkpoint: out.join(format!("{stem}_checkpoint")),
            weights: hac_paths(out, config.task, config.input),
            csv: out.join(format!("{stem}_curve.csv")),
            png: out.join(format!("{stem}_curve.png")),
        }
    }
}

fn mix(seed: u64, a: u64, b: u64) -> u64 {
    let mut h = seed ^ 0x9e37_79b9_7f4a_7c15;
    for v in [a, b] {
        h = (h ^ v).wrapping_mul(0x0100_0000_01b3).rotate_left(23);
    }
    h
}

/// Reads the checkpoint in `dir` if it is there (or the previous one, if a write was cut short).
fn read_checkpoint(dir: &Path) -> Result<Option<(HacTrainState, PathBuf)>, RlError> {
    let old = dir.with_extension("old");
    for d in [dir.to_path_buf(), old] {
        let state = d.join("state.json");
        if state.is_file() {
            let text = std::fs::read_to_string(&state).map_err(|e| RlError::io(&state, e))?;
            let s: HacTrainState = serde_json::from_str(&text).map_err(|e| RlError::Replay {
                path: state.clone(),
                problem: format!("not a hac training state ({e}); move it away to start afresh"),
            })?;
            return Ok(Some((s, d)));
        }
    }
    Ok(None)
}

/// Removes the `.new` and `.old` folders of checkpoint `dir` but the one a resume reads
/// (`reading`): a kill inside [`write_checkpoint`] leaves a half-written `.new`, or a `.old`
/// whose removal it cut short, and a run resumed with every round done writes no checkpoint
/// that would remove them.
fn forget_other_checkpoints(dir: &Path, reading: &Path) -> Result<(), RlError> {
    for other in [dir.with_extension("new"), dir.with_extension("old")] {
        if other != reading && other.exists() {
            std::fs::remove_dir_all(&other).map_err(|e| RlError::io(&other, e))?;
        }
    }
    Ok(())
}

fn write_checkpoint(
    dir: &Path,
    agent: &Td3,
    replay: &ReplayBuffer,
    state: &HacTrainState,
) -> Result<(), RlError> {
    let new = dir.with_extension("new");
    let old = dir.with_extension("old");
    if new.exists() {
        std::fs::remove_dir_all(&new).map_err(|e| RlError::io(&new, e))?;
    }
    agent.save(&new)?;
    replay.save(&new.join("replay.npz"))?;
    let text = serde_json::to_string_pretty(state)
        .map_err(|e| RlError::Config(format!("state serialisation: {e}")))?;
    clothcorr_io::write_atomic(&new.join("state.json"), |f| {
        std::io::Write::write_all(f, text.as_bytes())
    })
    .map_err(|e| RlError::io(&new, e))?;
    // Every moment leaves a whole checkpoint where `read_checkpoint` looks: `dir`, else `.old`.
    // `.old` is removed only while `dir` is there (with no `dir`, `.old` is the checkpoint a
    // resume reads, and removing it before `.new` became `dir` lost the run to a kill).
    if dir.exists() {
        if old.exists() {
            std::fs::remove_dir_all(&old).map_err(|e| RlError::io(&old, e))?;
        }
        std::fs::rename(dir, &old).map_err(|e| RlError::io(dir, e))?;
    }
    std::fs::rename(&new, dir).map_err(|e| RlError::io(dir, e))?;
    if old.exists() {
        std::fs::remove_dir_all(&old).map_err(|e| RlError::io(&old, e))?;
    }
    Ok(())
}

/// The demonstrator's hybrid action on `obs`: `oracle-flow`'s first arm, its pick moved to the
/// nearest observed point. **Privileged** (full state and goal).
fn demo_action(
    env: &crate::env::ClothEnv,
    obs: &HacObservation,
    map: &ActionMap,
) -> Option<(usize, [f32; 3])> {
    let state = env.state();
    let flow: Vec<Vector3<f32>> =
        env.goal().positions.iter().zip(&state.positions).map(|(g, p)| g - p).collect();
    let side = towel_side(env.mesh());
    let action = OracleFlow::default().pick_place_from_flow(&state.positions, &flow, side)?;
    let arm = action.arms.first()?;
    let point = (0..obs.pickable).min_by(|&a, &b| {
        let da = (obs.positions[a] - arm.pick).norm_squared();
        let db = (obs.positions[b] - arm.pick).norm_squared();
        da.total_cmp(&db)
    })?;
    Some((point, map.motion(obs.positions[point], arm.place)))
}

/// Samples an index from softmax(q / t).
fn sample_softmax(q: &[f32], t: f32, rng: &mut ChaCha8Rng) -> usize {
    let max = q.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let w: Vec<f32> = q.iter().map(|v| ((v - max) / t).exp()).collect();
    let total: f32 = w.iter().sum();
    let mut u = rng.random::<f32>() * total;
    for (i, wi) in w.iter().enumerate() {
        if u < *wi {
            return i;
        }
        u -= wi;
    }
    q.len().saturating_sub(1)
}

/// Mean final distance (mm), mean normalized improvement of the covered area and mean return
/// of `episodes` greedy episodes on seeds outside the training ones.
pub fn validate(
    agent: &Td3,
    config: &HacTrainConfig,
    observer: &HacObserver,
    episodes: usize,
) -> Result<(f32, f32, f32), RlError> {
    let nets = agent.nets();
    let device = burn::tensor::Device::default();
    let mut envs = VecEnv::new(&config.env, episodes.max(1))?;
    let seeds: Vec<u64> = (0..envs.envs.len() as u64)
        .map(|k| mix(config.seed ^ 0x5641_4c49_4441_5445, k, 0))
        .collect();
    envs.reset(&seeds)?;
    let map = ActionMap::for_towel(towel_side(envs.envs[0].mesh()));
    let mut ret = 0.0f32;
    for _ in 0..config.env.horizon {
        let obs = envs.observe(observer, 0)?;
        let mut actions = Vec::with_capacity(obs.len());
        for (o, env) in obs.iter().zip(&envs.envs) {
            let g = nets.greedy(o, &device)?;
            actions.push(map.pick_place(o.positions[g.point], g.motion, env.params())?);
        }
        ret += envs.step(&actions)?.iter().map(|s| s.reward).sum::<f32>();
    }
    let n = envs.envs.len() as f32;
    let mut dist = 0.0;
    let mut ni = 0.0;
    for env in &envs.envs {
        dist += env.distance_mm();
        let m = EpisodeMetrics::measure(env.mesh(), env.start(), env.state(), env.goal())?;
        ni += m.ni;
    }
    Ok((dist / n, ni / n, ret / n))
}

/// Runs (or resumes) the run of `config` in `out` to `config.rounds`.
pub fn train_hac(
    config: &HacTrainConfig,
    out: &Path,
    on_round: &mut dyn FnMut(&RoundReport<'_>),
) -> Result<HacTrainState, RlError> {
    config.validate()?;
    std::fs::create_dir_all(out).map_err(|e| RlError::io(out, e))?;
    let files = RunFiles::new(out, config);
    // The temporary files a killed run's writes left (only ours, of writers that are gone); a
    // cut-short checkpoint folder (`.new`) is replaced by the next checkpoint.
    for dir in [out.to_path_buf(), files.checkpoint.clone()] {
        for path in clothcorr_io::remove_stale_temps(&dir).map_err(|e| RlError::io(&dir, e))? {
            tracing::warn!("removed {}, the temporary file of a write cut short", path.display());
        }
    }
    let observer = HacObserver::new(config.input, config.points, config.corrnet.as_deref())?;
    let found = read_checkpoint(&files.checkpoint)?;
    if let Some((_, dir)) = &found {
        forget_other_checkpoints(&files.checkpoint, dir)?;
    }
    let (mut state, mut agent, mut replay) = match found {
        Some((saved, dir)) => {
            let mut same = saved.config.clone();
            same.rounds = config.rounds;
            if same != *config {
                return Err(RlError::Config(format!(
                    "{} holds a run of other settings; give the settings it was started with \
                     (only the rounds may change), or another --out",
                    dir.display()
                )));
            }
            let agent = Td3::load(&dir, config.td3.clone(), config.nets.clone(), saved.updates)?;
            let replay = ReplayBuffer::load(&dir.join("replay.npz"))?;
            tracing::info!(
                rounds = saved.rounds,
                updates = saved.updates,
                "hac: resuming {}",
                dir.display()
            );
            let mut s = saved;
            s.config = config.clone();
            (s, agent, replay)
        }
        None => (
            HacTrainState {
                config: config.clone(),
                rounds: 0,
                env_steps: 0,
                updates: 0,
                cloned: false,
                seconds: 0.0,
                curve: Vec::new(),
            },
            Td3::new(config.td3.clone(), config.nets.clone(), config.seed)?,
            ReplayBuffer::new(config.replay_capacity)?,
        ),
    };
    let mut envs = VecEnv::new(&config.env, config.envs)?;
    let map = ActionMap::for_towel(towel_side(envs.envs[0].mesh()));
    let device = burn::tensor::Device::default();
    let started = Instant::now();
    let base_seconds = state.seconds;
    let mut exported = false;
    while state.rounds < config.rounds {
        // A stop request abandons the round under way (here and before each vector step): what
        // is on disk is the last checkpoint, and a rerun resumes from it with the same bits.
        config.cancel.check()?;
        let r = state.rounds as u64;
        let seeds: Vec<u64> = (0..config.envs as u64).map(|k| mix(config.seed, r, k)).collect();
        envs.reset(&seeds)?;
        let demo = state.rounds < config.demo_rounds;
        let (mut ret, mut closs, mut aloss, mut qsum, mut nupd) =
            (0.0f32, 0.0f32, 0.0f32, 0.0f32, 0usize);
        for step in 0..config.env.horizon {
            config.cancel.check()?;
            let obs = envs.observe(&observer, mix(config.seed, r, 1000 + step as u64))?;
            let nets = (!demo).then(|| agent.nets());
            let mut choices = Vec::with_capacity(obs.len());
            for (k, (o, env)) in obs.iter().zip(&envs.envs).enumerate() {
                let mut rng = ChaCha8Rng::seed_from_u64(mix(
                    config.seed ^ 0xac7,
                    r,
                    (step * 1000 + k) as u64,
                ));
                let choice = match (&nets, demo) {
                    (_, true) => demo_action(env, o, &map)
                        .unwrap_or_else(|| (rng.random_range(0..o.pickable), [0.0; 3])),
                    (Some(nets), false) => {
                        let g = nets.greedy(o, &device)?;
                        let point = if replay.len() < config.learning_starts
                            || rng.random::<f32>() < config.uniform_pick
                        {
                            rng.random_range(0..o.pickable)
                        } else {
                            sample_softmax(&g.q, config.td3.temperature, &mut rng)
                        };
                        let motion = g.motions[point].map(|v| {
                            (v + normal_sample(&mut rng, config.motion_noise)).clamp(-1.0, 1.0)
                        });
                        (point, motion)
                    }
                    (None, false) => unreachable!("nets are built whenever the policy acts"),
                };
                choices.push(choice);
            }
            let actions: Vec<PickPlace> = choices
                .iter()
                .zip(&obs)
                .zip(&envs.envs)
                .map(|(((p, m), o), env)| map.pick_place(o.positions[*p], *m, env.params()))
                .collect::<Result<_, _>>()?;
            let outcomes = envs.step(&actions)?;
            let next = envs.observe(&observer, mix(config.seed, r, 1001 + step as u64))?;
            for (((o, n), (p, m)), out) in obs.into_iter().zip(next).zip(choices).zip(&outcomes) {
                ret += out.reward;
                replay.push(Transition {
                    obs: o,
                    pick: p,
                    motion: m,
                    reward: out.reward,
                    done: false,
                    next: n,
                    demo,
                })?;
            }
            state.env_steps += outcomes.len() as u64;
            if replay.len() >= config.learning_starts {
                for _ in 0..config.updates_per_step {
                    let mut rng =
                        ChaCha8Rng::seed_from_u64(mix(config.seed ^ 0x5eed, state.updates, 0));
                    let batch = replay.sample(config.batch, &mut rng);
                    let stats = agent.update(&batch, mix(config.seed, state.updates, 7))?;
                    state.updates += 1;
                    closs += stats.critic_loss;
                    aloss += stats.actor_loss.unwrap_or(0.0);
                    qsum += stats.q_mean;
                    nupd += 1;
                }
            }
        }
        if demo && state.rounds + 1 == config.demo_rounds && !state.cloned && config.bc_updates > 0
        {
            clone_actor(&mut agent, &replay, config, &mut state)?;
        }
        state.rounds += 1;
        let final_mm =
            envs.envs.iter().map(|e| e.distance_mm()).sum::<f32>() / envs.envs.len() as f32;
        let (eval_mm, eval_ni) = if config.eval_every > 0
            && (state.rounds % config.eval_every == 0 || state.rounds == config.rounds)
        {
            let (d, ni, _) = validate(&agent, config, &observer, config.eval_episodes)?;
            (Some(d), Some(ni))
        } else {
            (None, None)
        };
        let row = CurveRow {
            round: state.rounds,
            env_steps: state.env_steps,
            updates: state.updates,
            demo,
            train_return: ret / envs.envs.len() as f32,
            train_final_mm: final_mm,
            critic_loss: (nupd > 0).then(|| closs / nupd as f32),
            actor_loss: (nupd > 0)
                .then(|| aloss / (nupd as f32 / config.td3.policy_delay as f32).max(1.0)),
            q_mean: (nupd > 0).then(|| qsum / nupd as f32),
            eval_final_mm: eval_mm,
            eval_ni,
            seconds: clothcorr_io::json_stable(base_seconds + started.elapsed().as_secs_f64()),
        };
        tracing::debug!(?row, "hac round");
        state.curve.push(row);
        state.seconds = row.seconds;
        if state.rounds % config.checkpoint_every == 0 || state.rounds == config.rounds {
            write_checkpoint(&files.checkpoint, &agent, &replay, &state)?;
            // Continue from what was written: burn's batch-norm running statistics of a module
            // in memory can differ in the last bits from its record, and an interrupted run
            // continues from the record.
            agent = Td3::load(
                &files.checkpoint,
                config.td3.clone(),
                config.nets.clone(),
                state.updates,
            )?;
            export(&agent, &files, &state)?;
            exported = true;
            tracing::info!(
                round = state.rounds,
                env_steps = state.env_steps,
                updates = state.updates,
                train_final_mm = row.train_final_mm,
                eval_final_mm = ?row.eval_final_mm,
                "hac: checkpoint"
            );
        }
        on_round(&RoundReport { rounds: state.rounds, total: config.rounds, row: &row });
    }
    // A run killed between its last checkpoint and the export after it resumes with every
    // round done: the shipped weights and curves are then written from the checkpoint here,
    // or they would stay those of an earlier checkpoint (or be missing).
    if !exported && state.rounds > 0 {
        export(&agent, &files, &state)?;
    }
    Ok(state)
}

/// Writes the shipped actor and critic (what `--policy hac-…` loads) and the curves from the
/// agent of the checkpoint just written or loaded.
fn export(agent: &Td3, files: &RunFiles, state: &HacTrainState) -> Result<(), RlError> {
    let nets = agent.nets();
    save_model(&nets.actor, &nets.config, &files.weights[0])
        .map_err(|source| RlError::Net { what: "ActorMap", source })?;
    save_model(&nets.critic, &nets.config, &files.weights[1])
        .map_err(|source| RlError::Net { what: "CriticMap", source })?;
    write_curves(&files.csv, &files.png, &state.curve)
}

fn clone_actor(
    agent: &mut Td3,
    replay: &ReplayBuffer,
    config: &HacTrainConfig,
    state: &mut HacTrainState,
) -> Result<(), RlError> {
    let demos = replay.demos();
    for u in 0..config.bc_updates {
        let mut rng = ChaCha8Rng::seed_from_u64(mix(config.seed ^ 0xbc, u as u64, 0));
        let batch: Vec<&Transition> =
            (0..config.batch).map(|_| demos[rng.random_range(0..demos.len())]).collect();
        let loss = agent.clone_step(&batch, mix(config.seed, u as u64, 0xbc))?;
        if u % 50 == 0 {
            tracing::info!(step = u, loss, "hac: behaviour cloning");
        }
    }
    state.cloned = true;
    Ok(())
}
