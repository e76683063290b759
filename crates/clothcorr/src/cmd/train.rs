//! `clothcorr train flownet|picknet|picknet-visible|corrnet|...`: the networks from `clothcorr gen --kind fold`
//! data, into `models/` by default (resumable: rerun the same command to continue).

use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, Subcommand};
use clothcorr_tasks::FoldData;
use clothcorr_tasks::corr_data::PairFamily;
use clothcorr_train::{
    BlockKind, FlowHead, FlowNet3dConfig, GlobalContext, NodeDegree, Octaves, PickNet3dConfig,
    PickOutput, Progress, TrainConfig, VisiblePickNetConfig, build_pick_bank,
    estimate_pick_flows_cached, flow_error_vs_k, load_flownet, train_flownet_as, train_picknet,
};
use indicatif::{ProgressBar, ProgressStyle};

#[derive(Subcommand)]
pub enum TrainCommand {
    /// 3DFlowNet: weighted L2 to the ground-truth flow on the mesh graph, Adam.
    Flownet(TrainArgs),
    /// 3DPickNet1 and 3DPickNet2: weighted BCE to the picked particles, on ground-truth flow.
    Picknet(TrainArgs),
    /// Flow error of trained 3DFlowNet weights against the number of iterations K (thesis
    /// Fig. 4.10), on the validation split.
    FlowError(FlowErrorArgs),
    /// CorrNet (thesis §5.2.3): flow from the camera's visible cloud to the goal cloud, the
    /// thesis' L2 to the true flow of every point, on `clothcorr gen --kind corr` pairs.
    Corrnet(CorrNetArgs),
    /// CorrNet's error on held-out pairs: the MSE as the thesis and PyTorch's `nn.MSELoss`
    /// define it (m²) and per-point L2 errors (mm), per goal family.
    CorrError(CorrErrorArgs),
    /// 3DPickNet1/2 on the camera's visible points (a kNN graph of them, no mesh), the pick
    /// nets of `ffan:flow=corrnet`: on `clothcorr gen --kind corr` single-step pairs, their
    /// label flow as input, labelled by the picked particles' observed positions (privileged,
    /// training only). Files `picknet{1,2}_visible.*` in --out.
    PicknetVisible(PickNetVisibleArgs),
    /// HAC-Cloth (thesis ch. 5): TD3 with HACMan's hybrid update on the camera's visible cloud,
    /// for `--task fold|smooth` with `--input gt|estimated|goal-points|none`; resumable.
    Hac(super::train_hac::HacArgs),
    /// The pick bank `ffan:picks=bank` consults: every sample's observation, goal and picked
    /// particles, on a coarse grid of particles (`OUT/pick_bank.npz`).
    Pickbank(PickBankArgs),
}

#[derive(Args)]
pub struct PickBankArgs {
    /// Dataset folder from `clothcorr gen --kind fold`.
    #[arg(long)]
    pub data: PathBuf,
    /// Output folder; the bank is `OUT/pick_bank.npz` (written atomically).
    #[arg(long, default_value = "models")]
    pub out: PathBuf,
    /// The descriptors sample about GRID × GRID particles of the towel.
    #[arg(long, default_value_t = 12, value_parser = clap::value_parser!(u16).range(2..=64))]
    pub grid: u16,
    /// Key each example by this 3DFlowNet's estimate of its goal (FFAN's pipeline, as
    /// `train picknet --flow-net`) instead of the true goal, so that the bank is searched with
    /// the kind of flow it is given at run time. The estimates are kept in
    /// `DATA/pick_flows.npz` (the same cache as `train picknet --flow-net`, keyed by the net).
    #[arg(long)]
    pub flow_net: Option<PathBuf>,
    /// Use at most this many samples.
    #[arg(long)]
    pub limit: Option<usize>,
}

/// The settings every supervised trainer takes.
#[derive(Args)]
pub struct CommonTrainArgs {
    /// Dataset folder (`clothcorr gen --kind fold`; `--kind corr` for corrnet).
    #[arg(long)]
    pub data: PathBuf,
    /// Output folder (weights, state, loss CSV and PNG). Rerunning resumes.
    #[arg(long, default_value = "models")]
    pub out: PathBuf,
    /// Optimiser steps in all (a resumed run stops here too).
    #[arg(long, default_value_t = 2000)]
    pub steps: usize,
    /// Samples per step.
    #[arg(long, default_value_t = 1)]
    pub batch: usize,
    /// Adam learning rate (the thesis: 1e-3).
    #[arg(long, default_value_t = 1e-3, value_parser = super::finite_f64)]
    pub lr: f64,
    /// Learning rate at the last step, reached along a half cosine from --lr (default: constant
    /// --lr, as the thesis trains).
    #[arg(long, value_parser = super::finite_f64)]
    pub lr_end: Option<f64>,
    /// Share of samples held out for validation (the last ones).
    #[arg(long, default_value_t = 0.1, value_parser = super::finite_f32)]
    pub val_fraction: f32,
    /// Validation samples scored at each checkpoint.
    #[arg(long, default_value_t = 16)]
    pub val_samples: usize,
    /// Steps between checkpoints (weights, state, curve) and validations.
    #[arg(long, default_value_t = 100)]
    pub checkpoint_every: usize,
    /// Seed of the initial weights and of each step's samples.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Use at most this many samples.
    #[arg(long)]
    pub limit: Option<usize>,
    /// Start from these weights instead of a seeded initialisation (flownet and corrnet;
    /// fine-tuning, e.g. `--lr 1e-4 --lr-end 1e-5` after a constant-rate run); the architecture
    /// flags must match the file's.
    #[arg(long)]
    pub init: Option<PathBuf>,
}

impl CommonTrainArgs {
    fn config(&self) -> TrainConfig {
        TrainConfig {
            steps: self.steps,
            batch: self.batch,
            lr: self.lr,
            lr_end: self.lr_end,
            val_fraction: self.val_fraction,
            val_samples: self.val_samples,
            checkpoint_every: self.checkpoint_every,
            seed: self.seed,
            limit: self.limit,
            init: self.init.clone(),
            cancel: super::interrupt::on_sigint(),
            ..TrainConfig::default()
        }
    }
}

#[derive(Args)]
pub struct TrainArgs {
    #[command(flatten)]
    pub common: CommonTrainArgs,
    /// Flow net only: name of the run's files (`NAME.safetensors`, `NAME_state.json`, ...).
    /// `flownet_aligned` in the models folder is the net FFAN's second pass (after alignment)
    /// uses when it is there.
    #[arg(long, default_value = "flownet")]
    pub name: String,
    /// Loss weight of the ground-truth pick particles.
    #[arg(long, default_value_t = 10.0, value_parser = super::finite_f32)]
    pub pick_weight: f32,
    /// 3DFlowNet's attention block (flownet only): `cross` (one cross-attention, the thesis'
    /// `T`) or `full` (DCP's block, with self-attention over both clouds).
    #[arg(long, value_enum, default_value_t = Transformer::Cross)]
    pub transformer: Transformer,
    /// 3DFlowNet's flow readout (flownet only): `soft-correspondence` (an attention onto the
    /// goal's points plus an MLP residual, TAX-Pose's) or `mlp` (the thesis' MLP head).
    #[arg(long, value_enum, default_value_t = FlowHeadArg::Mlp)]
    pub flow_head: FlowHeadArg,
    /// Octaves of 3DFlowNet's positional encoding of the input coordinates (flownet only; 0:
    /// raw xyz, the thesis).
    #[arg(long, default_value_t = 0)]
    pub positional_octaves: usize,
    /// 3DFlowNet's first layer also sees each node's degree in the mesh graph (flownet only;
    /// off: the thesis), so that corners and borders are told apart.
    #[arg(long)]
    pub node_degree: bool,
    /// 3DPickNet1/2's head also sees the towel-wide max of the last graph layer's features
    /// (picknet only; off: the thesis' per-node head).
    #[arg(long)]
    pub global_context: bool,
    /// 3DPickNet1/2's GATConv layers, so graph hops each node sees (picknet only; thesis: 3,
    /// about 2 cm of a 48 × 48 towel).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u16).range(1..=12))]
    pub gat_layers: u16,
    /// 3DPickNet1/2's attention heads per GATConv layer, of 16 channels each, so the graph
    /// features' width is 16 × this (picknet only; default 4, width 64).
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u16).range(1..=16))]
    pub pick_heads: u16,
    /// 3DPickNet1/2's head MLP hidden width (picknet only).
    #[arg(long, default_value_t = 64, value_parser = clap::value_parser!(u16).range(1..=1024))]
    pub pick_hidden: u16,
    /// 3DPickNet1/2's loss (picknet only): `bce` (per-node weighted BCE, the thesis) or
    /// `softmax` (cross-entropy of one distribution over the nodes and "no pick", which also
    /// decides PickNet2's one arm or two).
    #[arg(long, value_enum, default_value_t = PickLossArg::Bce)]
    pub pick_loss: PickLossArg,
    /// 3DPickNet1/2 also see two channels from the goal cloud per particle: the goal points
    /// within 1.5 mesh spacings and the highest of them (picknet only; off: `[xyz, flow]`).
    #[arg(long)]
    pub goal_layers: bool,
    /// 3DFlowNet's target (flownet only): for a flat (symmetric) observation, the relabelling of
    /// the goal under the towel's 8 grid symmetries closest to the prediction, since the inputs
    /// cannot tell a turned goal from a fold of another corner (off: the generator's labels, the
    /// thesis).
    #[arg(long)]
    pub symmetric_flow: bool,
    /// 3DPickNet1/2 are trained on this 3DFlowNet's estimate of the flow (FFAN's pipeline: one
    /// pass, RANSAC alignment, a second pass) instead of the ground truth (picknet only), so that
    /// they learn the flow they are given at run time.
    #[arg(long)]
    pub flow_net: Option<PathBuf>,
}

#[derive(Args)]
pub struct CorrNetArgs {
    #[command(flatten)]
    pub common: CommonTrainArgs,
    /// Name of the run's files (`NAME.safetensors`, `NAME_state.json`, ...).
    #[arg(long, default_value = "corrnet")]
    pub name: String,
    /// Points N per observation: the dataset's (`gen --points`).
    #[arg(long)]
    pub points: usize,
    /// Points M of the goal cloud the network sees (farthest point sampling of the complete
    /// goal; default N).
    #[arg(long)]
    pub goal_points: Option<usize>,
    /// Neighbours per point of the encoders' kNN graphs (TAX-Pose: 20).
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u16).range(1..=64))]
    pub knn: u16,
    /// Widths of the DGCNN edge convolutions (TAX-Pose: 64,64,128,256).
    #[arg(long, value_delimiter = ',', default_value = "64,64,128,256")]
    pub edge_channels: Vec<usize>,
    /// Embedding width of the encoders and the attention (TAX-Pose: 512).
    #[arg(long, default_value_t = 512)]
    pub emb_dims: usize,
    /// Attention heads (must divide --emb-dims; TAX-Pose: 4).
    #[arg(long, default_value_t = 4)]
    pub heads: usize,
    /// Map each training pair by one of the eight axis-keeping turns and mirrors of the plane.
    #[arg(long)]
    pub augment: bool,
    /// The encoders see world coordinates instead of each cloud centred on its own centroid
    /// (TAX-Pose's): the goals are not turned or moved relative to the observation, and a
    /// shared frame lets an unmoved point find itself at the same place in the goal.
    #[arg(long)]
    pub world_frame: bool,
    /// Octaves of the positional code the correspondence logits also compare (0: the
    /// cross-attention's weights are the correspondence, TAX-Pose's). With --world-frame it
    /// starts as a soft nearest neighbour: a point that stays finds itself in the goal.
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u16).range(0..=12))]
    pub positional_octaves: u16,
}

#[derive(Args)]
pub struct PickNetVisibleArgs {
    #[command(flatten)]
    pub common: CommonTrainArgs,
    /// Neighbours per point of the kNN graph the GAT layers run on.
    #[arg(long, default_value_t = 16, value_parser = clap::value_parser!(u16).range(1..=64))]
    pub knn: u16,
    /// The head also sees the cloud-wide max of the last graph layer's features (off: the
    /// thesis' per-node head).
    #[arg(long)]
    pub global_context: bool,
    /// GATConv layers (thesis: 3).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u16).range(1..=12))]
    pub gat_layers: u16,
    /// Attention heads per GATConv layer, of 16 channels each.
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u16).range(1..=16))]
    pub pick_heads: u16,
    /// The head MLP's hidden width.
    #[arg(long, default_value_t = 64, value_parser = clap::value_parser!(u16).range(1..=1024))]
    pub pick_hidden: u16,
    /// The loss: `bce` (per-point weighted BCE, the thesis) or `softmax` (one distribution over
    /// the points and "no pick").
    #[arg(long, value_enum, default_value_t = PickLossArg::Bce)]
    pub pick_loss: PickLossArg,
    /// BCE weight of the labelled points (`--pick-loss bce`).
    #[arg(long, default_value_t = 10.0, value_parser = super::finite_f32)]
    pub pick_weight: f32,
    /// Map each training pair by one of the eight axis-keeping turns and mirrors of the plane.
    #[arg(long)]
    pub augment: bool,
}

#[derive(Args)]
pub struct CorrErrorArgs {
    /// Dataset folder from `clothcorr gen --kind corr`.
    #[arg(long)]
    pub data: PathBuf,
    /// The CorrNet weights to measure.
    #[arg(long, default_value = "models/corrnet.safetensors")]
    pub weights: PathBuf,
    /// Pairs scored (the first of the held-out ones).
    #[arg(long, default_value_t = 200)]
    pub samples: usize,
    /// Share of pairs held out (the last ones); 1 scores the whole folder (a test set).
    #[arg(long, default_value_t = 0.1, value_parser = super::finite_f32)]
    pub val_fraction: f32,
    /// Also write the report as JSON here (keys `mse`, `mean_l2_mm`, `l2_quantiles_mm`,
    /// `zero_flow_mse`, `families`, ...).
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Run the network at this many points N (and goal points M = N) instead of those it was
    /// trained at, on a dataset made with `--points N` (its layers do not depend on N).
    #[arg(long)]
    pub points: Option<usize>,
    /// Also draw the thesis' Fig. 5.8 here (PNG): for the first scored pair of each goal
    /// family, the observation, the goal, CorrNet's correspondences and the true ones, from
    /// above, each point in the colour of its observed position.
    #[arg(long)]
    pub picture: Option<PathBuf>,
}

#[derive(Clone, Copy, clap::ValueEnum)]
pub enum Transformer {
    Cross,
    Full,
}

#[derive(Clone, Copy, clap::ValueEnum)]
pub enum PickLossArg {
    Bce,
    Softmax,
}

#[derive(Clone, Copy, clap::ValueEnum)]
pub enum FlowHeadArg {
    Mlp,
    SoftCorrespondence,
}

#[derive(Args)]
pub struct FlowErrorArgs {
    /// Dataset folder from `clothcorr gen --kind fold`.
    #[arg(long)]
    pub data: PathBuf,
    /// The 3DFlowNet weights to measure.
    #[arg(long, default_value = "models/flownet.safetensors")]
    pub weights: PathBuf,
    /// The values of K.
    #[arg(long, value_delimiter = ',', default_value = "1,2,3,4")]
    pub ks: Vec<usize>,
    /// Validation samples scored.
    #[arg(long, default_value_t = 32)]
    pub samples: usize,
    /// Share of samples held out for validation (the last ones).
    #[arg(long, default_value_t = 0.1, value_parser = super::finite_f32)]
    pub val_fraction: f32,
    /// Also write the rows as JSON here (`{"rows": [{"k", "mse_m2", "mean_mm"}], ...}`), e.g.
    /// for `scripts/figures/ffan_figures.py`.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

pub fn run(command: TrainCommand) -> anyhow::Result<()> {
    match command {
        TrainCommand::Flownet(a) => train(a, "flownet"),
        TrainCommand::Picknet(a) => train(a, "picknet"),
        TrainCommand::FlowError(a) => run_flow_error(a),
        TrainCommand::Pickbank(a) => run_pick_bank(a),
        TrainCommand::Corrnet(a) => run_corrnet(a),
        TrainCommand::Hac(a) => super::train_hac::run_hac(a),
        TrainCommand::PicknetVisible(a) => run_picknet_visible(a),
        TrainCommand::CorrError(a) => run_corr_error(a),
    }
}

/// Estimates the pick nets' (or the bank's) input flows with `net`, kept in `cache`.
fn estimate_flows(
    data: &mut FoldData,
    net: &std::path::Path,
    cache: &std::path::Path,
) -> anyhow::Result<()> {
    let bar = ProgressBar::new(data.samples.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} flows estimated, eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let from_cache =
        estimate_pick_flows_cached(data, net, cache, &mut |i| bar.set_position(i as u64 + 1))
            .with_context(|| format!("estimating the input flows with {}", net.display()))?;
    bar.finish_and_clear();
    if from_cache {
        println!("input flows read from {}", cache.display());
    }
    Ok(())
}

fn run_pick_bank(args: PickBankArgs) -> anyhow::Result<()> {
    let started = std::time::Instant::now();
    // A killed run's temporary file: the bank is written whole or not at all.
    super::interrupt::clean_stale_temps(&args.out);
    let mut data = FoldData::load(&args.data, args.limit)
        .with_context(|| format!("loading {}", args.data.display()))?;
    if let Some(net) = &args.flow_net {
        estimate_flows(&mut data, net, &args.data.join("pick_flows.npz"))?;
    }
    let bank = build_pick_bank(&data, args.grid as usize)
        .with_context(|| format!("building the pick bank from {}", args.data.display()))?;
    let path = clothcorr_policies::ffan::bank::BankPicks::path(&args.out);
    // Stopped during the build: nothing is written (a rerun builds the bank again).
    super::interrupt::on_sigint().check()?;
    bank.save(&path).with_context(|| format!("writing {}", path.display()))?;
    println!(
        "pick bank: {} examples (goals: {}), {} descriptor particles, {:.1} s; wrote {}",
        bank.examples.len(),
        args.flow_net
            .as_ref()
            .map_or("the true ones".to_owned(), |p| format!("estimated by {}", p.display())),
        bank.points.len(),
        started.elapsed().as_secs_f64(),
        path.display()
    );
    Ok(())
}

/// The progress bar of a training run.
fn step_bar(steps: usize) -> ProgressBar {
    let bar = ProgressBar::new(steps as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} steps, {per_sec}, eta {eta} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar
}

fn show_step(bar: &ProgressBar, p: &Progress) {
    bar.set_position(p.step as u64);
    if let Some(r) = p.last {
        bar.set_message(format!("train {:.3e} val {:.3e} ({:.2} mm)", r.train, r.val, r.val_mm));
        tracing::info!(
            step = r.step,
            train = r.train,
            val = r.val,
            val_mm = r.val_mm,
            seconds = r.seconds,
            "checkpoint"
        );
    }
}

fn print_final(which: &str, state: &clothcorr_train::TrainState, config: &TrainConfig) {
    if let Some(r) = state.curve.last() {
        println!(
            "{which}: step {} of {}, {:.0} s of training ({:.3} s/step), train loss {:.4e}, val loss {:.4e}, val {:.2} mm",
            state.step,
            config.steps,
            state.seconds,
            state.seconds / state.step.max(1) as f64,
            r.train,
            r.val,
            r.val_mm
        );
    }
}

fn train(args: TrainArgs, which: &str) -> anyhow::Result<()> {
    let mut data = FoldData::load(&args.common.data, args.common.limit)
        .with_context(|| format!("loading {}", args.common.data.display()))?;
    if which == "picknet" && args.common.init.is_some() {
        anyhow::bail!("--init is for train flownet; the pick nets resume from --out instead");
    }
    if which == "picknet" && args.name != "flownet" {
        anyhow::bail!("--name is for train flownet; the pick nets' files are picknet1/picknet2");
    }
    if let (Some(net), "picknet") = (&args.flow_net, which) {
        // Kept beside the run, so that resuming it does not estimate them again.
        estimate_flows(&mut data, net, &args.common.out.join("pick_flows.npz"))?;
    }
    let config = TrainConfig {
        pick_weight: args.pick_weight,
        symmetric_flow: args.symmetric_flow,
        flow_net: args.flow_net.clone(),
        goal_layers: args.goal_layers,
        ..args.common.config()
    };
    let (train_range, val_range) = data.split(config.val_fraction);
    println!(
        "{which}: {} training and {} validation samples from {}, {} particles, to {}",
        train_range.len(),
        val_range.len(),
        args.common.data.display(),
        data.mesh.len(),
        args.common.out.display()
    );
    let bar = step_bar(config.steps);
    let mut on_step = |p: &Progress| show_step(&bar, p);
    let state = if which == "flownet" {
        let model_config = FlowNet3dConfig::new()
            .with_transformer(match args.transformer {
                Transformer::Cross => BlockKind::Cross,
                Transformer::Full => BlockKind::Full,
            })
            .with_flow_head(match args.flow_head {
                FlowHeadArg::Mlp => FlowHead::Mlp,
                FlowHeadArg::SoftCorrespondence => FlowHead::SoftCorrespondence,
            })
            .with_positional_octaves(Octaves(args.positional_octaves))
            .with_node_degree(NodeDegree(args.node_degree));
        train_flownet_as(&data, &args.common.out, &args.name, &config, &model_config, &mut on_step)
    } else {
        let model_config = PickNet3dConfig::picknet1()
            .with_global_context(GlobalContext(args.global_context))
            .with_gat_layers(args.gat_layers as usize)
            .with_heads(args.pick_heads as usize)
            .with_mlp_hidden(args.pick_hidden as usize)
            .with_output(match args.pick_loss {
                PickLossArg::Bce => PickOutput::Sigmoid,
                PickLossArg::Softmax => PickOutput::Softmax,
            });
        train_picknet(&data, &args.common.out, &config, &model_config, &mut on_step)
    }
    .with_context(|| format!("training {which} into {}", args.common.out.display()))?;
    bar.finish_and_clear();
    print_final(which, &state, &config);
    println!("wrote {}/{which}*", args.common.out.display());
    Ok(())
}

fn run_flow_error(args: FlowErrorArgs) -> anyhow::Result<()> {
    let data = FoldData::load(&args.data, None)
        .with_context(|| format!("loading {}", args.data.display()))?;
    let model = load_flownet(&args.weights)
        .with_context(|| format!("loading {}", args.weights.display()))?;
    let (_, val) = data.split(args.val_fraction);
    let idx: Vec<usize> = val.take(args.samples).collect();
    println!("flow error on {} validation samples of {}", idx.len(), args.data.display());
    println!("{:>3} {:>14} {:>12}", "K", "mse (m^2)", "epe (mm)");
    let rows = flow_error_vs_k(&model, &data, &idx, &args.ks)?;
    for &(k, mse, epe) in &rows {
        println!("{k:>3} {mse:>14.4e} {epe:>12.2}");
    }
    if let Some(path) = &args.json {
        let rows: Vec<_> = rows
            .iter()
            .map(|&(k, mse, epe)| serde_json::json!({"k": k, "mse_m2": mse, "mean_mm": epe}))
            .collect();
        let doc = serde_json::json!({
            "data": args.data.display().to_string(),
            "weights": args.weights.display().to_string(),
            "samples": idx.len(),
            "rows": rows,
        });
        let text = serde_json::to_string_pretty(&doc)?;
        super::interrupt::on_sigint().check()?;
        clothcorr_io::write_atomic(path, |f| std::io::Write::write_all(f, text.as_bytes()))
            .with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

fn corrnet_config(args: &CorrNetArgs) -> clothcorr_train::CorrNetConfig {
    let encoder = clothcorr_train::DgcnnConfig::new()
        .with_channels(args.edge_channels.clone())
        .with_emb_dims(args.emb_dims)
        .with_centre_input(!args.world_frame);
    let hidden = [args.emb_dims / 2, args.emb_dims / 4, args.emb_dims / 8].map(|w| w.max(8));
    clothcorr_train::CorrNetConfig::new()
        .with_encoder(encoder)
        .with_attention_heads(args.heads)
        .with_residual_hidden(hidden.to_vec())
        .with_knn(args.knn as usize)
        .with_points(args.points)
        .with_goal_points(args.goal_points.unwrap_or(args.points))
        .with_positional_octaves(clothcorr_train::Octaves(args.positional_octaves as usize))
}

fn run_corrnet(args: CorrNetArgs) -> anyhow::Result<()> {
    let data = clothcorr_tasks::CorrData::load(&args.common.data, args.common.limit)
        .with_context(|| format!("loading {}", args.common.data.display()))?;
    let config = TrainConfig { augment: args.augment, ..args.common.config() };
    let model_config = corrnet_config(&args);
    let (train_range, val_range) = data.split(config.val_fraction);
    println!(
        "corrnet: {} training and {} validation pairs ({:?}, {}) from {}, N = {}, M = {}, to {}",
        train_range.len(),
        val_range.len(),
        data.corr.goals,
        if data.corr.complete { "complete" } else { "visible" },
        args.common.data.display(),
        model_config.points,
        model_config.goal_points,
        args.common.out.display()
    );
    let bar = step_bar(config.steps);
    let mut on_step = |p: &Progress| show_step(&bar, p);
    let state = clothcorr_train::train_corrnet(
        &data,
        &args.common.out,
        &args.name,
        &config,
        &model_config,
        &mut on_step,
    )
    .with_context(|| format!("training corrnet into {}", args.common.out.display()))?;
    bar.finish_and_clear();
    print_final("corrnet", &state, &config);
    println!("wrote {}/{}*", args.common.out.display(), args.name);
    Ok(())
}

fn run_picknet_visible(args: PickNetVisibleArgs) -> anyhow::Result<()> {
    if args.common.init.is_some() {
        anyhow::bail!("--init is for train flownet and corrnet; the pick nets resume from --out");
    }
    let data = clothcorr_tasks::CorrData::load(&args.common.data, args.common.limit)
        .with_context(|| format!("loading {}", args.common.data.display()))?;
    let config = TrainConfig {
        pick_weight: args.pick_weight,
        augment: args.augment,
        ..args.common.config()
    };
    let net = PickNet3dConfig::picknet1()
        .with_global_context(GlobalContext(args.global_context))
        .with_gat_layers(args.gat_layers as usize)
        .with_heads(args.pick_heads as usize)
        .with_mlp_hidden(args.pick_hidden as usize)
        .with_output(match args.pick_loss {
            PickLossArg::Bce => PickOutput::Sigmoid,
            PickLossArg::Softmax => PickOutput::Softmax,
        });
    let model_config = VisiblePickNetConfig::new(net).with_knn(args.knn as usize);
    let val = clothcorr_train::visible_pick_val(&data, config.val_fraction);
    println!(
        "picknet-visible: {} pairs with picks ({} held out) from {} ({}, N = {}), to {}",
        clothcorr_train::pick_pairs(&data).len(),
        val.len(),
        args.common.data.display(),
        if data.corr.complete { "complete" } else { "visible" },
        data.corr.points,
        args.common.out.display()
    );
    let bar = step_bar(config.steps);
    let mut on_step = |p: &Progress| show_step(&bar, p);
    let state = clothcorr_train::train_picknet_visible(
        &data,
        &args.common.out,
        &config,
        &model_config,
        None,
        &mut on_step,
    )
    .with_context(|| format!("training picknet-visible into {}", args.common.out.display()))?;
    bar.finish_and_clear();
    print_final("picknet-visible", &state, &config);
    let (net1, net2) = clothcorr_train::load_visible_picknets(&args.common.out)?;
    let r =
        clothcorr_train::visible_pick_report(&net1, &net2, &data, &val, None, config.pick_weight)?;
    println!(
        "  on all {} held-out pairs: first pick {:.1} mm from a picked particle ({:.1} % within 2 cm), second pick {:.1} mm ({} two-arm pairs), arm count right in {:.1} %",
        r.pairs,
        r.first_mm,
        100.0 * r.first_within_2cm,
        r.second_mm,
        r.two_arm_pairs,
        100.0 * r.arms_right
    );
    println!("wrote {}/picknet{{1,2}}_visible*", args.common.out.display());
    Ok(())
}

fn run_corr_error(args: CorrErrorArgs) -> anyhow::Result<()> {
    let data = clothcorr_tasks::CorrData::load(&args.data, None)
        .with_context(|| format!("loading {}", args.data.display()))?;
    let (model, mut config) = clothcorr_train::load_corrnet(&args.weights)
        .with_context(|| format!("loading {}", args.weights.display()))?;
    let trained_points = config.points;
    if let Some(n) = args.points {
        config.points = n;
        config.goal_points = n;
    }
    let idx: Vec<usize> = if args.val_fraction >= 1.0 {
        (0..data.samples.len()).take(args.samples).collect()
    } else {
        data.split(args.val_fraction).1.take(args.samples).collect()
    };
    let bar = ProgressBar::new(1);
    bar.set_style(
        ProgressStyle::with_template("{spinner} scoring {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_spinner()),
    );
    bar.set_message(format!("{} pairs", idx.len()));
    bar.enable_steady_tick(std::time::Duration::from_millis(200));
    let report = clothcorr_train::corr_error(&model, &config, &data, &idx).with_context(|| {
        format!("scoring {} on {}", args.weights.display(), args.data.display())
    })?;
    bar.finish_and_clear();
    println!(
        "{} on {} held-out pairs of {} ({}, {}, N = {}):",
        args.weights.display(),
        report.pairs,
        args.data.display(),
        data.corr.goals.name(),
        if data.corr.complete { "complete" } else { "visible" },
        data.corr.points
    );
    println!(
        "  mse {:.3e} m^2 (zero flow {:.3e}), mean L2 {:.2} mm, L2 quantiles 50/90/95/99 % {:.2} / {:.2} / {:.2} / {:.2} mm",
        report.mse,
        report.zero_flow_mse,
        report.mean_l2_mm,
        report.l2_quantiles_mm[0],
        report.l2_quantiles_mm[1],
        report.l2_quantiles_mm[2],
        report.l2_quantiles_mm[3]
    );
    for f in &report.families {
        println!(
            "  {:<12} {:>5} pairs, mse {:.3e} m^2, mean L2 {:.2} mm",
            f.family, f.pairs, f.mse, f.mean_l2_mm
        );
    }
    if let Some(path) = &args.picture {
        let mut rows = Vec::new();
        for family in [PairFamily::SingleStep, PairFamily::Crumpled] {
            rows.extend(idx.iter().copied().find(|&i| data.samples[i].family == family));
        }
        clothcorr_train::write_corr_picture(&model, &config, &data, &rows, path)
            .with_context(|| format!("drawing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    if let Some(path) = &args.json {
        let doc = serde_json::json!({
            "data": args.data.display().to_string(),
            "weights": args.weights.display().to_string(),
            "goals": data.corr.goals.name(),
            "complete": data.corr.complete,
            "points": data.corr.points,
            "goal_points": config.goal_points,
            "trained_points": trained_points,
            "pairs": report.pairs,
            "mse": report.mse,
            "mean_l2_mm": report.mean_l2_mm,
            "l2_quantiles_mm": report.l2_quantiles_mm,
            "l2_quantile_levels": [0.5, 0.9, 0.95, 0.99],
            "zero_flow_mse": report.zero_flow_mse,
            "families": report.families,
        });
        let text = serde_json::to_string_pretty(&doc)?;
        super::interrupt::on_sigint().check()?;
        clothcorr_io::write_atomic(path, |f| std::io::Write::write_all(f, text.as_bytes()))
            .with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}
