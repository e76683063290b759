//! `clothcorr train hac`: HAC-Cloth's TD3 training (clothcorr-rl), resumable from `--out`.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, ValueEnum};
use clothcorr_nets::models::{HacMapConfig, PointNet2Config};
use clothcorr_policies::hac::{HacInput, HacTask};
use clothcorr_rl::{EnvConfig, HacTrainConfig, RoundReport, Td3Config, train_hac};
use clothcorr_tasks::FoldGenerator;
use indicatif::{ProgressBar, ProgressStyle};

/// `--task`.
#[derive(Clone, Copy, ValueEnum)]
pub enum TaskArg {
    /// A folded goal from the flat towel.
    Fold,
    /// The flat towel at the centre from a crumpled, folded or flipped start.
    Smooth,
}

/// `--input`.
#[derive(Clone, Copy, ValueEnum)]
pub enum InputArg {
    /// Ground-truth correspondences (privileged).
    Gt,
    /// CorrNet's correspondences to the goal's complete cloud.
    Estimated,
    /// The goal's complete cloud as input.
    GoalPoints,
    /// No goal input (smoothing).
    None,
}

/// `--generator` of the folding goals.
#[derive(Clone, Copy, ValueEnum)]
pub enum GeneratorArg {
    /// The broad family.
    Wide,
    /// A boundary particle towards the centre.
    Centre,
}

#[derive(Args)]
pub struct HacArgs {
    /// What to learn.
    #[arg(long, value_enum)]
    pub task: TaskArg,
    /// The goal input.
    #[arg(long, value_enum)]
    pub input: InputArg,
    /// Output folder: the checkpoint, `hac_{task}_{input}_{actor,critic}.safetensors` and the
    /// curves. Rerunning the same command resumes from its checkpoint.
    #[arg(long)]
    pub out: PathBuf,
    /// Rounds to run to (each: every environment reset and acting --horizon times).
    #[arg(long, default_value_t = 200)]
    pub rounds: usize,
    /// Environments stepped together (in parallel).
    #[arg(long, default_value_t = 4)]
    pub envs: usize,
    /// Actions per training episode (thesis: folding 2, smoothing 5).
    #[arg(long)]
    pub horizon: Option<usize>,
    /// Most folds in a training folding goal.
    #[arg(long, default_value_t = 1)]
    pub max_goal_folds: usize,
    /// Fold generator of the goals and folded starts.
    #[arg(long, value_enum, default_value_t = GeneratorArg::Wide)]
    pub generator: GeneratorArg,
    /// Rounds acted by the demonstrator (oracle-flow's first arm; privileged) first.
    #[arg(long, default_value_t = 25)]
    pub demo_rounds: usize,
    /// Behaviour-cloning steps of the actor on the demonstrations.
    #[arg(long, default_value_t = 200)]
    pub bc_updates: usize,
    /// Weight of the behaviour-cloning term in the actor's TD3 loss (0: none).
    #[arg(long, default_value_t = 1.0, value_parser = super::finite_f32)]
    pub bc_weight: f32,
    /// TD3 updates after each vector step.
    #[arg(long, default_value_t = 2)]
    pub updates_per_step: usize,
    /// Transitions per update.
    #[arg(long, default_value_t = 16)]
    pub batch: usize,
    /// No update before the buffer holds this many transitions.
    #[arg(long, default_value_t = 64)]
    pub learning_starts: usize,
    /// Replay buffer capacity.
    #[arg(long, default_value_t = 4000)]
    pub replay_capacity: usize,
    /// Discount.
    #[arg(long, default_value_t = 0.9, value_parser = super::finite_f32)]
    pub gamma: f32,
    /// Adam's learning rate of the actor and the critic.
    #[arg(long, default_value_t = 1e-4, value_parser = super::finite_f64)]
    pub lr: f64,
    /// Divides every width of the PointNet++ backbones and heads (1: HACMan's sizes).
    #[arg(long, default_value_t = 4)]
    pub width_divisor: usize,
    /// Observed points.
    #[arg(long, default_value_t = 400)]
    pub points: usize,
    /// Validation every this many rounds (0: never).
    #[arg(long, default_value_t = 10)]
    pub eval_every: usize,
    /// Validation episodes.
    #[arg(long, default_value_t = 8)]
    pub eval_episodes: usize,
    /// Checkpoint every this many rounds.
    #[arg(long, default_value_t = 5)]
    pub checkpoint_every: usize,
    /// CorrNet's weights for `--input estimated`.
    #[arg(long, default_value = "models/corrnet_visible_400.safetensors")]
    pub corrnet_weights: PathBuf,
    /// Seed of everything.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// The run's settings from the flags.
pub fn hac_config(args: &HacArgs) -> HacTrainConfig {
    let task = match args.task {
        TaskArg::Fold => HacTask::Fold,
        TaskArg::Smooth => HacTask::Smooth,
    };
    let input = match args.input {
        InputArg::Gt => HacInput::Gt,
        InputArg::Estimated => HacInput::Estimated,
        InputArg::GoalPoints => HacInput::GoalPoints,
        InputArg::None => HacInput::None,
    };
    let horizon = args.horizon.unwrap_or(match task {
        HacTask::Fold => 2,
        HacTask::Smooth => 5,
    });
    let generator = match args.generator {
        GeneratorArg::Wide => FoldGenerator::Wide,
        GeneratorArg::Centre => FoldGenerator::Centre,
    };
    HacTrainConfig {
        task,
        input,
        points: args.points,
        envs: args.envs,
        env: EnvConfig { task, horizon, generator, max_goal_folds: args.max_goal_folds },
        rounds: args.rounds,
        demo_rounds: args.demo_rounds,
        bc_updates: args.bc_updates,
        learning_starts: args.learning_starts,
        updates_per_step: args.updates_per_step,
        batch: args.batch,
        replay_capacity: args.replay_capacity,
        eval_every: args.eval_every,
        eval_episodes: args.eval_episodes,
        checkpoint_every: args.checkpoint_every,
        seed: args.seed,
        td3: Td3Config {
            gamma: args.gamma,
            actor_lr: args.lr,
            critic_lr: args.lr,
            bc_weight: args.bc_weight,
            ..Td3Config::default()
        },
        nets: HacMapConfig::new().with_backbone(
            PointNet2Config::new()
                .with_in_channels(input.channels())
                .with_width_divisor(args.width_divisor)
                .with_batch_norm(false),
        ),
        corrnet: (input == HacInput::Estimated).then(|| args.corrnet_weights.clone()),
        cancel: super::interrupt::on_sigint(),
        ..HacTrainConfig::default()
    }
}

pub fn run_hac(args: HacArgs) -> anyhow::Result<()> {
    let config = hac_config(&args);
    println!(
        "hac: {} with input {}, {} envs × horizon {}, {} rounds ({} demonstrated), width ÷{}, to {}",
        config.task.name(),
        config.input.name(),
        config.envs,
        config.env.horizon,
        config.rounds,
        config.demo_rounds,
        args.width_divisor,
        args.out.display()
    );
    let bar = ProgressBar::new(config.rounds as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} rounds, eta {eta} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let mut on_round = |r: &RoundReport<'_>| {
        bar.set_position(r.rounds as u64);
        let eval = r.row.eval_final_mm.map(|v| format!(", val {v:.1} mm")).unwrap_or_default();
        bar.set_message(format!(
            "train {:.1} mm{eval}, {} updates",
            r.row.train_final_mm, r.row.updates
        ));
    };
    let state = train_hac(&config, &args.out, &mut on_round)
        .with_context(|| format!("training hac into {}", args.out.display()))?;
    bar.finish_and_clear();
    let last_eval = state.curve.iter().rev().find_map(|r| r.eval_final_mm);
    println!(
        "hac: {} rounds, {} environment steps, {} updates, {:.0} s{}",
        state.rounds,
        state.env_steps,
        state.updates,
        state.seconds,
        last_eval.map(|v| format!("; validation {v:.2} mm")).unwrap_or_default()
    );
    Ok(())
}
