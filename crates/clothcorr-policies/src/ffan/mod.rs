//! FabricFlowAlignNet (FFAN, thesis ch. 4): per-particle flow from the observed cloth to the
//! goal, refined iteratively (thesis Algorithm 2), used to align a rotated goal by RANSAC, then
//! turned into a pick-and-place: pick(s) chosen on the flow, place = pick + flow at the pick.
//!
//! The pipeline is independent of where the flow comes from: a [`FlowEstimator`] is either the
//! ground truth ([`GroundTruthFlow`], privileged) or 3DFlowNet (`NetFlow`, in [`net`]). Picks
//! come from a [`PickSelector`]: 3DPickNet1/2 when weights exist ([`net`]), else
//! [`FlowPickSelector`] (the longest flow and a far second, the rule `oracle-flow` uses).
//!
//! The particles' positions are the clouds, as in the thesis (SoftGym particles, and the mesh
//! graph the networks run on is the simulator's: privileged information, see docs/policies.md).
//! [`visible`] is the same pipeline on what a camera sees (`flow=corrnet`): CorrNet's flow on
//! the visible points, no particles and no mesh.

pub mod bank;
pub mod features;
pub mod lookahead;
pub mod net;
pub mod refine;
pub mod symmetry;
pub mod visible;

use clothcorr_geom::{RansacConfig, ransac_rigid_from_flow};
use clothcorr_sim::{Arm, ClothMesh, PickPlace, SimParams};
use clothcorr_tasks::{Decision, Observation, Policy, Privilege, TaskError};
use nalgebra::{Isometry3, Point3, Vector3};

use crate::config::{
    BankFit, BankPlace, FfanConfig, FlowSource, PickSource, Refine, SecondPass, SecondPick,
    SymmetryAverage,
};
use crate::{OracleFlow, OracleFlowParams, PolicyError};
use refine::RefineParams;
use symmetry::{Symmetries, SymmetrizedFlow};

/// Something that estimates per-particle flow (goal − observation) between two clouds of the
/// same towel.
pub trait FlowEstimator: Send {
    /// A short name (`gt`, `net`).
    fn name(&self) -> &str;
    /// Whether it reads the ground truth (privileged).
    fn is_ground_truth(&self) -> bool {
        false
    }
    /// Flow from `obs[i]` to its estimated place in the goal, m, one per particle.
    fn flow(
        &mut self,
        obs: &[Point3<f32>],
        goal: &[Point3<f32>],
        mesh: &ClothMesh,
    ) -> Result<Vec<Vector3<f32>>, TaskError>;
}

/// The ground-truth flow `goal[i] − obs[i]` (privileged: the particle correspondence is known).
#[derive(Debug, Clone, Copy, Default)]
pub struct GroundTruthFlow;

impl FlowEstimator for GroundTruthFlow {
    fn name(&self) -> &str {
        "gt"
    }

    fn is_ground_truth(&self) -> bool {
        true
    }

    fn flow(
        &mut self,
        obs: &[Point3<f32>],
        goal: &[Point3<f32>],
        _mesh: &ClothMesh,
    ) -> Result<Vec<Vector3<f32>>, TaskError> {
        check_clouds(obs, goal)?;
        Ok(obs.iter().zip(goal).map(|(o, g)| g - o).collect())
    }
}

fn symmetries(which: SymmetryAverage) -> Option<Symmetries> {
    match which {
        SymmetryAverage::Off => None,
        SymmetryAverage::Mesh => Some(Symmetries::Mesh),
        SymmetryAverage::Grid => Some(Symmetries::Grid),
    }
}

/// Builds the `ffan` policy `config` describes with the weights in [`net::models_dir`].
pub fn make_ffan(config: &FfanConfig) -> Result<Ffan, TaskError> {
    make_ffan_in(config, &net::models_dir())
}

/// [`make_ffan`] with the weights in `dir`.
pub fn make_ffan_in(config: &FfanConfig, dir: &std::path::Path) -> Result<Ffan, TaskError> {
    let name = config.label();
    let params = FfanParams {
        iters: config.iters as usize,
        align: config.align.is_on(),
        refine: (config.refine == Refine::Parts).then(RefineParams::default),
        snap_m: config.snap * 1e-3,
        lookahead: config.look.get().map(|n| lookahead::LookaheadParams::square(n as usize)),
        ..FfanParams::default()
    };
    let mut estimator: Box<dyn FlowEstimator> = match config.flow {
        FlowSource::Gt => Box::new(GroundTruthFlow),
        FlowSource::Net => net_flow(&net::flownet_path(dir))?,
        FlowSource::Corrnet => {
            return Err(PolicyError::WrongBuilder {
                setting: name.clone(),
                fix: "flow=corrnet runs on the camera's points; build it with ffan::visible::make_visible_ffan",
            }
            .at(name));
        }
    };
    let aligned_net = config.flow == FlowSource::Net
        && config.align.is_on()
        && config.pass2 == SecondPass::Aligned;
    let mut aligned_estimator = if aligned_net {
        let path = net::aligned_flownet_path(dir);
        if !path.is_file() {
            return Err(PolicyError::Missing {
                what: "aligned-goal 3DFlowNet (pass2=aligned)",
                path,
                fix: "train it with `clothcorr train flownet --name flownet_aligned` or pass pass2=same",
            }
            .at(name));
        }
        Some(net_flow(&path)?)
    } else {
        None
    };
    if let Some(which) = symmetries(config.sym) {
        estimator = Box::new(SymmetrizedFlow::new(estimator, which));
        aligned_estimator = aligned_estimator
            .map(|e| Box::new(SymmetrizedFlow::new(e, which)) as Box<dyn FlowEstimator>);
    }
    let pick_nets_allowed = matches!(config.picks, PickSource::Auto | PickSource::Net);
    // `members=N` extends the pick nets that make the final choice: the aligned-goal ones
    // with `pass2=aligned` (when they are there), else the first pass' ones.
    let members_of_aligned = aligned_estimator.is_some()
        && pick_nets_allowed
        && net::aligned_picknet_paths(dir).iter().all(|p| p.is_file());
    let configure = |mut p: net::NetPicks,
                     base: [std::path::PathBuf; 2],
                     members: bool|
     -> Result<Box<dyn PickSelector>, TaskError> {
        if let Some(t) = config.second.get() {
            p.min_second = t;
        }
        p.second_by_flow = config.second_pick == SecondPick::Flow;
        p.symmetries = symmetries(config.pick_sym);
        for k in (2..=config.members as usize).filter(|_| members) {
            p.add_member_files(net::member_paths(&base, k))?;
        }
        Ok(Box::new(p))
    };
    // The bank decides after either pass, in place of every pick net, so none is loaded.
    let (picks, aligned_picks) = match config.picks {
        PickSource::Bank => {
            let mut bank = bank::BankPicks::load(&bank::BankPicks::path(dir))?;
            bank.neighbours = config.bank_k as usize;
            bank.shape_weight = config.bank_shape;
            bank.shortlist = config.bank_list as usize;
            bank.place_from_examples = config.bank_place == BankPlace::Examples;
            bank.rigid_shape = config.bank_fit == BankFit::Rigid;
            bank.turn_search = config.bank_turn.is_on();
            (Box::new(bank) as Box<dyn PickSelector>, None)
        }
        PickSource::Rule => (Box::<FlowPickSelector>::default() as Box<dyn PickSelector>, None),
        PickSource::Auto | PickSource::Net => {
            let required = config.picks == PickSource::Net;
            let picks: Box<dyn PickSelector> = match net_picks(&name, dir, required)? {
                Some(p) => configure(p, net::picknet_paths(dir), !members_of_aligned)?,
                None => Box::<FlowPickSelector>::default(),
            };
            // The aligned-goal pick nets go with the aligned-goal flow net.
            let aligned_picks = match &aligned_estimator {
                Some(_) => {
                    let base = net::aligned_picknet_paths(dir);
                    match net::NetPicks::load_files(base.clone())? {
                        Some(p) => Some(configure(p, base, true)?),
                        None => None,
                    }
                }
                None => None,
            };
            (picks, aligned_picks)
        }
    };
    let mut ffan = Ffan::new(name, estimator, picks, params);
    ffan.aligned_estimator = aligned_estimator;
    ffan.aligned_picks = aligned_picks;
    Ok(ffan)
}

fn net_flow(path: &std::path::Path) -> Result<Box<dyn FlowEstimator>, TaskError> {
    Ok(Box::new(net::NetFlow::load(path)?))
}

fn net_picks(
    name: &str,
    dir: &std::path::Path,
    required: bool,
) -> Result<Option<net::NetPicks>, TaskError> {
    match net::NetPicks::load(dir)? {
        Some(p) => Ok(Some(p)),
        None if required => Err(PolicyError::Missing {
            what: "3DPickNet weights",
            path: dir.to_owned(),
            fix: "train them with `clothcorr train picknet` or pass picks=rule",
        }
        .at(name)),
        None => Ok(None),
    }
}

/// Checks that two clouds are non-empty, finite and of the same length.
pub fn check_clouds(obs: &[Point3<f32>], goal: &[Point3<f32>]) -> Result<(), TaskError> {
    if obs.is_empty() {
        return Err(TaskError::Empty { what: "observed cloud" });
    }
    if goal.len() != obs.len() {
        return Err(TaskError::ParticleCountMismatch {
            what: "goal cloud",
            expected: obs.len(),
            got: goal.len(),
        });
    }
    for (what, cloud) in [("observed cloud", obs), ("goal cloud", goal)] {
        if let Some(index) = cloud.iter().position(|p| !p.coords.iter().all(|c| c.is_finite())) {
            return Err(TaskError::NotFinite { what, index });
        }
    }
    Ok(())
}

/// [`check_clouds`], and that the clouds are of `mesh`'s towel (one point per particle).
pub fn check_clouds_of(
    obs: &[Point3<f32>],
    goal: &[Point3<f32>],
    mesh: &ClothMesh,
) -> Result<(), TaskError> {
    check_clouds(obs, goal)?;
    if obs.len() != mesh.len() {
        return Err(TaskError::ParticleCountMismatch {
            what: "observed cloud",
            expected: mesh.len(),
            got: obs.len(),
        });
    }
    Ok(())
}

/// Thesis Algorithm 2: `iters` passes of `estimator`, each moving the cloud by the flow it
/// estimated, the flows summed. `iters == 0` is treated as 1.
pub fn iterative_flow(
    estimator: &mut dyn FlowEstimator,
    obs: &[Point3<f32>],
    goal: &[Point3<f32>],
    mesh: &ClothMesh,
    iters: usize,
) -> Result<Vec<Vector3<f32>>, TaskError> {
    let mut moved = obs.to_vec();
    let mut total = vec![Vector3::zeros(); obs.len()];
    for _ in 0..iters.max(1) {
        let f = estimator.flow(&moved, goal, mesh)?;
        if f.len() != obs.len() {
            return Err(TaskError::ParticleCountMismatch {
                what: "estimated flow",
                expected: obs.len(),
                got: f.len(),
            });
        }
        if let Some(index) = f.iter().position(|v| !v.iter().all(|c| c.is_finite())) {
            return Err(TaskError::NotFinite { what: "estimated flow", index });
        }
        for ((t, m), v) in total.iter_mut().zip(&mut moved).zip(&f) {
            *t += v;
            *m += v;
        }
    }
    Ok(total)
}

/// Chooses the pick(s) and places from the cloud and its flow (to the aligned goal).
pub trait PickSelector: Send {
    /// A short name (`flow-rule`, `picknet`).
    fn name(&self) -> &str;
    /// The action, or `None` when there is nothing worth doing; `goal` is the (aligned) goal
    /// cloud the flow runs to.
    fn select(
        &mut self,
        positions: &[Point3<f32>],
        flow: &[Vector3<f32>],
        goal: &[Point3<f32>],
        mesh: &ClothMesh,
    ) -> Result<Option<PickPlace>, TaskError>;

    /// Actions worth trying ([`lookahead`]), [`PickSelector::select`]'s first: up to `firsts`
    /// first picks, each with one arm and with up to `seconds` second arms. The default offers
    /// `select`'s action alone.
    fn candidates(
        &mut self,
        positions: &[Point3<f32>],
        flow: &[Vector3<f32>],
        goal: &[Point3<f32>],
        mesh: &ClothMesh,
        _firsts: usize,
        _seconds: usize,
    ) -> Result<Vec<PickPlace>, TaskError> {
        Ok(self.select(positions, flow, goal, mesh)?.into_iter().collect())
    }
}

/// The rule [`OracleFlow`] uses, on whatever flow it is given: first pick = the longest flow,
/// second = the longest among particles far from the first, one arm when the second is short;
/// place = pick + flow.
#[derive(Debug, Clone, Default)]
pub struct FlowPickSelector {
    /// The oracle whose rule (and settings) picks and places.
    pub rule: OracleFlow,
}

impl PickSelector for FlowPickSelector {
    fn name(&self) -> &str {
        "flow-rule"
    }

    fn select(
        &mut self,
        positions: &[Point3<f32>],
        flow: &[Vector3<f32>],
        _goal: &[Point3<f32>],
        mesh: &ClothMesh,
    ) -> Result<Option<PickPlace>, TaskError> {
        Ok(self.rule.pick_place_from_flow(positions, flow, towel_side(mesh)))
    }
}

/// The towel's longer side in its rest pose, m.
pub fn towel_side(mesh: &ClothMesh) -> f32 {
    (mesh.rows.max(mesh.cols).saturating_sub(1)) as f32 * mesh.spacing
}

/// The action for two chosen pick particles: place = pick + flow (on the table); one arm when
/// the second is missing, within `min_separation` (m, in xy) of the first, or its flow is shorter
/// than `min_flow` (m).
pub fn action_from_picks(
    positions: &[Point3<f32>],
    flow: &[Vector3<f32>],
    first: usize,
    second: Option<usize>,
    min_separation: f32,
    min_flow: f32,
) -> PickPlace {
    let arm = |k: usize| {
        let pick = positions[k];
        let goal = pick + flow[k];
        Arm { pick, place: Point3::new(goal.x, goal.y, 0.0) }
    };
    match second {
        Some(s)
            if s != first
                && (positions[s].xy() - positions[first].xy()).norm() >= min_separation
                && flow[s].norm() >= min_flow =>
        {
            PickPlace::two_arms(arm(first), arm(s))
        }
        _ => PickPlace { arms: vec![arm(first)] },
    }
}

/// Settings of [`Ffan`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FfanParams {
    /// Passes of iterative flow estimation K. The thesis chose K = 3 by the flow error on its
    /// validation set (its Fig. 4.10); the same measurement on the shipped 3DFlowNet
    /// (`clothcorr train flow-error`, docs/findings.md) gives K = 1 the lowest error (42.4 mm, rising to
    /// 55.0 at K = 4), so 1 is the default here and `iters=3` the thesis' setting.
    pub iters: usize,
    /// Align the goal by RANSAC on the flow before choosing the action.
    pub align: bool,
    /// RANSAC settings (its seed is mixed with the episode seed).
    pub ransac: RansacConfig,
    /// Stop once the mean estimated flow (after alignment) is below this, m.
    pub done_mean_flow_m: f32,
    /// Sharpen the final flow against the (aligned) goal cloud ([`refine::refine_flow`]).
    pub refine: Option<RefineParams>,
    /// Keep the goal where it is when RANSAC's `goal_from_obs` moves the observed particles by
    /// a mean of at most this, m. Why: on aligned goals RANSAC on the first pass' flow lands a
    /// mean 10 mm (median 7 mm) off the identity, and the action then chases the misplaced
    /// goal; a goal turned so little needs no alignment for the flow net either. 0: always
    /// align (the thesis).
    pub snap_m: f32,
    /// Choose among the pick selector's candidates by simulating each ([`lookahead`];
    /// privileged: the true dynamics). `None`: the selector's own choice (the thesis).
    pub lookahead: Option<lookahead::LookaheadParams>,
}

impl Default for FfanParams {
    fn default() -> Self {
        Self {
            iters: 1,
            align: true,
            ransac: RansacConfig { iterations: 200, inlier_threshold: 0.01, seed: 0 },
            done_mean_flow_m: OracleFlowParams::default().done_mean_flow_m,
            refine: None,
            snap_m: 0.0,
            lookahead: None,
        }
    }
}

/// What one FFAN decision found (for tests, logs and the benchmark).
#[derive(Debug, Clone)]
pub struct FfanPlan {
    /// `goal_from_obs` found by RANSAC (identity without alignment).
    pub goal_from_obs: Isometry3<f32>,
    /// RANSAC's inlier count (0 without alignment).
    pub inliers: usize,
    /// Whether the aligned-goal nets took over after alignment.
    pub specialist: bool,
    /// The final flow from the observation to the aligned goal.
    pub flow: Vec<Vector3<f32>>,
    /// The goal as the pick selector saw it: moved onto the observation by `goal_from_obs`⁻¹.
    pub aligned_goal: Vec<Point3<f32>>,
    /// The action (`None`: nothing worth doing).
    pub action: Option<PickPlace>,
}

/// The FFAN policy (`ffan`): flow estimator + iterations + RANSAC alignment + pick selection.
pub struct Ffan {
    name: String,
    /// The flow estimator of the first pass (and of the pass after alignment, when there is no
    /// [`Ffan::aligned_estimator`]).
    pub estimator: Box<dyn FlowEstimator>,
    /// The estimator of the pass after alignment, when it is another one (`pass2=aligned`).
    pub aligned_estimator: Option<Box<dyn FlowEstimator>>,
    /// The pick selector that goes with [`Ffan::aligned_estimator`] (pick nets trained on
    /// aligned goals), when there is one.
    pub aligned_picks: Option<Box<dyn PickSelector>>,
    /// The pick selector, for every flow not made by [`Ffan::aligned_estimator`].
    pub picks: Box<dyn PickSelector>,
    /// Iterations, alignment, refinement, lookahead and the stopping rule.
    pub params: FfanParams,
    seed: u64,
}

impl Ffan {
    /// An FFAN policy called `name` (what `eval` prints).
    pub fn new(
        name: impl Into<String>,
        estimator: Box<dyn FlowEstimator>,
        picks: Box<dyn PickSelector>,
        params: FfanParams,
    ) -> Self {
        Self {
            name: name.into(),
            estimator,
            aligned_estimator: None,
            aligned_picks: None,
            picks,
            params,
            seed: 0,
        }
    }

    /// The whole pipeline on one (observation, goal) pair.
    pub fn plan(
        &mut self,
        obs: &[Point3<f32>],
        goal: &[Point3<f32>],
        mesh: &ClothMesh,
    ) -> Result<FfanPlan, TaskError> {
        check_clouds(obs, goal)?;
        let k = self.params.iters;
        let mut flow = iterative_flow(self.estimator.as_mut(), obs, goal, mesh, k)?;
        let mut goal_from_obs = Isometry3::identity();
        let mut inliers = 0;
        let mut aligned_goal = std::borrow::Cow::Borrowed(goal);
        let mut specialist = false;
        if self.params.align {
            let config =
                RansacConfig { seed: self.params.ransac.seed ^ self.seed, ..self.params.ransac };
            let (t, n) =
                align_planar(obs, &flow, &config).map_err(|e| self.fail(PolicyError::Ransac(e)))?;
            let moves = obs.iter().map(|p| (t * p - p).norm()).sum::<f32>() / obs.len() as f32;
            if moves > self.params.snap_m {
                goal_from_obs = t;
            }
            inliers = n;
            let obs_from_goal = goal_from_obs.inverse();
            let aligned: Vec<Point3<f32>> = goal.iter().map(|g| obs_from_goal * g).collect();
            let second = match self.aligned_estimator.as_mut() {
                Some(e) => {
                    specialist = true;
                    e.as_mut()
                }
                None => self.estimator.as_mut(),
            };
            flow = iterative_flow(second, obs, &aligned, mesh, k)?;
            aligned_goal = std::borrow::Cow::Owned(aligned);
        }
        if let Some(refine) = &self.params.refine {
            flow = refine::refine_flow(obs, &aligned_goal, mesh, &flow, refine)?.flow;
        }
        let mean = flow.iter().map(|f| f.norm()).sum::<f32>() / flow.len() as f32;
        let action = if mean < self.params.done_mean_flow_m {
            None
        } else {
            self.selector(specialist).select(obs, &flow, &aligned_goal, mesh)?
        };
        let aligned_goal = aligned_goal.into_owned();
        Ok(FfanPlan { goal_from_obs, inliers, specialist, flow, aligned_goal, action })
    }

    /// The pick selector for the flow `plan` ends with: the aligned-goal pick nets when the
    /// aligned-goal flow net gave it (`specialist`), else the first pass' selector.
    fn selector(&mut self, specialist: bool) -> &mut dyn PickSelector {
        match self.aligned_picks.as_deref_mut() {
            Some(p) if specialist => p,
            _ => self.picks.as_mut(),
        }
    }

    fn fail(&self, e: PolicyError) -> TaskError {
        e.at(self.name.clone())
    }
}

/// The turn of `t` about z, degrees in (−180, 180] (the heading of its image of the x axis).
pub fn yaw_deg(t: &Isometry3<f32>) -> f32 {
    let x = t.rotation * Vector3::x();
    x.y.atan2(x.x).to_degrees()
}

/// Most tilt of the z axis, degrees, for a RANSAC transform to count as a turn on the table.
const MAX_TILT_DEG: f32 = 20.0;

/// `goal_from_obs` as a turn about z and a shift in xy, from RANSAC on the flow, and its inlier
/// count.
///
/// A fold maps the folded part of the towel by a rigid flip about the fold line, so RANSAC may
/// return that flip (for a half fold it holds as many particles as the unmoved half). A transform
/// that tilts z by more than `MAX_TILT_DEG` (20°) is taken to be such a flip and RANSAC is run again on
/// the particles it did not explain. The inliers are then refitted as a planar transform (the
/// goal differs from the observation by a turn on the table, not a tilt).
pub fn align_planar(
    obs: &[Point3<f32>],
    flow: &[Vector3<f32>],
    config: &RansacConfig,
) -> Result<(Isometry3<f32>, usize), clothcorr_geom::GeomError> {
    let tilt =
        |t: &Isometry3<f32>| (t.rotation * Vector3::z()).z.clamp(-1.0, 1.0).acos().to_degrees();
    let mut found = ransac_rigid_from_flow(obs, flow, config)?;
    let mut index: Vec<usize> = (0..obs.len()).collect();
    if tilt(&found.transform) > MAX_TILT_DEG {
        let rest: Vec<usize> = (0..obs.len()).filter(|&i| !found.inliers[i]).collect();
        if rest.len() >= 3 {
            let pts: Vec<Point3<f32>> = rest.iter().map(|&i| obs[i]).collect();
            let fl: Vec<Vector3<f32>> = rest.iter().map(|&i| flow[i]).collect();
            if let Ok(second) = ransac_rigid_from_flow(&pts, &fl, config)
                && tilt(&second.transform) <= MAX_TILT_DEG
            {
                found = second;
                index = rest;
            }
        }
    }
    let src: Vec<Point3<f32>> = index.iter().map(|&i| obs[i]).collect();
    let dst: Vec<Point3<f32>> = index.iter().map(|&i| obs[i] + flow[i]).collect();
    let weights: Vec<f32> = found.inliers.iter().map(|&m| f32::from(u8::from(m))).collect();
    let planar = clothcorr_geom::fit_rigid_planar(&src, &dst, Some(&weights))?;
    Ok((planar, found.inlier_count))
}

impl Policy for Ffan {
    fn name(&self) -> &str {
        &self.name
    }

    fn reset(&mut self, seed: u64) {
        self.seed = seed;
    }

    fn privileges(&self) -> Vec<Privilege> {
        // The clouds are the simulator's particles, labelled alike in observation and goal, and
        // the networks (and the flow rule's towel size) read the mesh.
        let mut p = vec![Privilege::FullState, Privilege::MeshGraph];
        if self.estimator.is_ground_truth() {
            p.push(Privilege::GroundTruthFlow);
        }
        if self.params.lookahead.is_some() {
            p.push(Privilege::SimulatorLookahead);
        }
        p
    }

    fn act(&mut self, obs: &Observation<'_>) -> Result<Decision, TaskError> {
        let plan = self.plan(
            &obs.privileged.state.positions,
            &obs.privileged.goal.positions,
            obs.privileged.mesh,
        )?;
        Ok(match (&plan.action, self.params.lookahead) {
            (Some(_), Some(look)) => Decision::Act(self.look_ahead(obs, &plan, look)?),
            (Some(a), None) => Decision::Act(clamp(a.clone(), obs)),
            (None, _) => Decision::Done,
        })
    }
}

impl Ffan {
    /// The candidate whose simulated result lies nearest observation + estimated flow.
    fn look_ahead(
        &mut self,
        obs: &Observation<'_>,
        plan: &FfanPlan,
        look: lookahead::LookaheadParams,
    ) -> Result<PickPlace, TaskError> {
        let positions = &obs.privileged.state.positions;
        let candidates: Vec<PickPlace> = self
            .selector(plan.specialist)
            .candidates(
                positions,
                &plan.flow,
                &plan.aligned_goal,
                obs.privileged.mesh,
                look.firsts,
                look.seconds,
            )?
            .into_iter()
            .map(|a| clamp(a, obs))
            .collect();
        let target: Vec<Point3<f32>> =
            positions.iter().zip(&plan.flow).map(|(p, f)| p + f).collect();
        let choice = lookahead::best_by_simulation(
            obs.privileged.towel,
            obs.params,
            obs.privileged.state,
            &candidates,
            &target,
        )?;
        tracing::debug!(candidates = candidates.len(), best = choice.best, "ffan lookahead");
        candidates.into_iter().nth(choice.best).ok_or_else(|| self.fail(PolicyError::NoCandidates))
    }
}

/// Keeps every point inside the simulator's workspace (a goal may lie partly outside it).
pub(crate) fn clamp(action: PickPlace, obs: &Observation<'_>) -> PickPlace {
    clamp_to_workspace(action, obs.params)
}

/// `action` with every pick and place moved inside the workspace of `params`.
pub(crate) fn clamp_to_workspace(mut action: PickPlace, params: &SimParams) -> PickPlace {
    let (lo, hi) = (params.workspace_min, params.workspace_max);
    for arm in &mut action.arms {
        for p in [&mut arm.pick, &mut arm.place] {
            for a in 0..3 {
                p[a] = p[a].clamp(lo[a], hi[a]);
            }
        }
    }
    action
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    fn mesh() -> ClothMesh {
        ClothMesh::grid(12, 12, 0.025).unwrap()
    }

    fn flat(mesh: &ClothMesh) -> Vec<Point3<f32>> {
        let half = (mesh.cols - 1) as f32 * mesh.spacing / 2.0;
        (0..mesh.rows * mesh.cols)
            .map(|k| {
                let (i, j) = (k / mesh.cols, k % mesh.cols);
                Point3::new(j as f32 * mesh.spacing - half, i as f32 * mesh.spacing - half, 0.0)
            })
            .collect()
    }

    /// A corner fold: particles with i + j < 5 flipped over the line i + j = 5 onto the towel.
    fn corner_fold(mesh: &ClothMesh, cloud: &[Point3<f32>]) -> Vec<Point3<f32>> {
        let s = mesh.spacing;
        (0..cloud.len())
            .map(|k| {
                let (i, j) = ((k / mesh.cols) as f32, (k % mesh.cols) as f32);
                if i + j < 5.0 {
                    let (ni, nj) = (5.0 - j, 5.0 - i);
                    let p = cloud[k] + Vector3::new((nj - j) * s, (ni - i) * s, 0.01);
                    Point3::new(p.x, p.y, p.z)
                } else {
                    cloud[k]
                }
            })
            .collect()
    }

    /// Flow that gets only half of the way each pass: iterating must converge to the truth.
    struct HalfWay;

    impl FlowEstimator for HalfWay {
        fn name(&self) -> &str {
            "half"
        }
        fn flow(
            &mut self,
            obs: &[Point3<f32>],
            goal: &[Point3<f32>],
            _mesh: &ClothMesh,
        ) -> Result<Vec<Vector3<f32>>, TaskError> {
            Ok(obs.iter().zip(goal).map(|(o, g)| (g - o) * 0.5).collect())
        }
    }

    #[test]
    fn iterations_sum_the_flows() {
        let m = mesh();
        let obs = flat(&m);
        let goal = corner_fold(&m, &obs);
        let err = |k: usize| {
            let f = iterative_flow(&mut HalfWay, &obs, &goal, &m, k).unwrap();
            f.iter()
                .zip(obs.iter().zip(&goal))
                .map(|(f, (o, g))| (g - o - f).norm())
                .fold(0.0f32, f32::max)
        };
        let (e1, e3) = (err(1), err(3));
        assert!(e1 > 0.01, "one pass leaves half the flow: {e1}");
        assert!((e3 - e1 / 4.0).abs() < 1e-5, "three passes leave an eighth: {e3} vs {e1}");
    }

    #[test]
    fn ransac_alignment_undoes_a_turned_goal() {
        let m = mesh();
        let obs = flat(&m);
        let folded = corner_fold(&m, &obs);
        let turn = Isometry3::from_parts(
            Vector3::new(0.03, -0.02, 0.0).into(),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 2.0),
        );
        let goal: Vec<Point3<f32>> = folded.iter().map(|p| turn * p).collect();
        let mut ffan = Ffan::new(
            "ffan",
            Box::new(GroundTruthFlow),
            Box::<FlowPickSelector>::default(),
            FfanParams::default(),
        );
        let plan = ffan.plan(&obs, &goal, &m).unwrap();
        let angle = plan.goal_from_obs.rotation.angle_to(&turn.rotation).to_degrees();
        assert!(angle < 1.0, "alignment off by {angle}°");
        // After alignment the flow is the fold alone: the far corner of the fold moves, the rest
        // does not.
        let still = plan.flow.iter().filter(|f| f.norm() < 0.003).count();
        assert!(still > obs.len() * 3 / 4, "{still} of {} particles still", obs.len());
        let action = plan.action.unwrap();
        assert_eq!(action.arms[0].pick, obs[0], "the folded corner is picked first");
        // Without alignment the picks chase the turn instead.
        ffan.params.align = false;
        let plan = ffan.plan(&obs, &goal, &m).unwrap();
        assert!(plan.flow.iter().filter(|f| f.norm() < 0.003).count() < obs.len() / 10);
    }

    #[test]
    fn a_small_alignment_snaps_to_the_identity_and_a_large_one_does_not() {
        let m = mesh();
        let obs = flat(&m);
        let folded = corner_fold(&m, &obs);
        // A goal moved by 6 mm: RANSAC on the true flow finds the shift; `snap_m` above it keeps
        // the goal where it is, below it lets the alignment stand.
        let shift = Isometry3::translation(0.006, 0.0, 0.0);
        let goal: Vec<Point3<f32>> = folded.iter().map(|p| shift * p).collect();
        let mut ffan = Ffan::new(
            "ffan",
            Box::new(GroundTruthFlow),
            Box::<FlowPickSelector>::default(),
            FfanParams { snap_m: 0.01, ..FfanParams::default() },
        );
        let plan = ffan.plan(&obs, &goal, &m).unwrap();
        assert_eq!(plan.goal_from_obs, Isometry3::identity());
        // The flow then runs to the goal as it lies, shift included.
        let still = plan.flow.iter().filter(|f| f.norm() < 0.003).count();
        assert_eq!(still, 0, "every particle must follow the 6 mm shift");
        ffan.params.snap_m = 0.003;
        let plan = ffan.plan(&obs, &goal, &m).unwrap();
        assert!((plan.goal_from_obs.translation.vector.x - 0.006).abs() < 1e-3);
    }

    #[test]
    fn one_arm_when_picks_are_close_and_bad_input_is_an_error() {
        let m = mesh();
        let obs = flat(&m);
        let flow = vec![Vector3::new(0.1, 0.0, 0.0); obs.len()];
        assert_eq!(action_from_picks(&obs, &flow, 0, Some(1), 0.05, 0.01).arms.len(), 1);
        assert_eq!(
            action_from_picks(&obs, &flow, 0, Some(obs.len() - 1), 0.05, 0.01).arms.len(),
            2
        );
        let a = action_from_picks(&obs, &flow, 0, None, 0.05, 0.01);
        assert!((a.arms[0].place - (obs[0] + flow[0])).norm() < 1e-6);
        let mut ffan = Ffan::new(
            "ffan",
            Box::new(GroundTruthFlow),
            Box::<FlowPickSelector>::default(),
            FfanParams::default(),
        );
        assert!(ffan.plan(&obs, &obs[..3], &m).is_err());
        assert!(ffan.plan(&[], &[], &m).is_err());
        let mut nan = obs.clone();
        nan[4].x = f32::NAN;
        assert!(matches!(ffan.plan(&obs, &nan, &m), Err(TaskError::NotFinite { index: 4, .. })));
        // Goal reached: nothing to do.
        assert!(ffan.plan(&obs, &obs, &m).unwrap().action.is_none());
    }
}
