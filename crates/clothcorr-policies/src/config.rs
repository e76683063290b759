//! Typed policy configuration.
//!
//! Every policy's options are a serde struct ([`FfanConfig`], [`OracleFlowConfig`], …) that
//! rejects unknown keys, takes enums for choices and is read from TOML. A configuration is
//! named three ways, all resolved by [`resolve`]:
//!
//! - a **preset** from [`PRESETS_TOML`] (`ffan`, `ffan-best`, …: names scripts rely on);
//! - a **TOML file**: `policy = "ffan"` (or `preset = "ffan-best"`) and any keys;
//! - a **compact label**, `ffan:pass2=aligned,snap=50`: the policy's kind and its keys.
//!
//! `--set key=value` overrides any of them. Whatever names it, a configuration's
//! [`PolicyConfig::label`] is the compact label of its non-default keys, which is what JSON files
//! and tables call the policy. Keys that give the policy privileged information (the
//! simulator's full state, the mesh graph, ground-truth flow, simulated lookahead, the goal's
//! complete cloud) are reported by [`PolicyConfig::privileges`].

use std::collections::BTreeMap;
use std::fmt;
use std::path::Path;

use clothcorr_tasks::Privilege;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// The shipped presets (`crates/clothcorr-policies/presets.toml`): one table per preset, its
/// keys those of the policy it names plus a `description`.
pub const PRESETS_TOML: &str = include_str!("../presets.toml");

/// The kinds of policy, by the name their compact labels start with.
pub const POLICY_KINDS: [&str; 5] = ["ffan", "hac", "oracle-flow", "oracle-replay", "random"];

/// What went wrong in naming or configuring a policy. Every message names the key, the value
/// and what would be accepted.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// Neither a preset, a policy kind, nor a file.
    #[error(
        "no preset or policy called `{name}`; the presets are {presets} (`clothcorr policy list`), a compact label starts with one of {kinds}, and a file ends in .toml"
    )]
    Unknown {
        /// What was asked for.
        name: String,
        /// The presets, comma-separated.
        presets: String,
        /// The policy kinds, comma-separated.
        kinds: String,
    },
    /// An item of a compact label or `--set` that is not `key=value`.
    #[error("`{item}`: expected key=value")]
    NotKeyValue {
        /// The item.
        item: String,
    },
    /// The same key twice in one label, or in two `--set`s.
    #[error("{key} is given twice ({first} and {second}); give each key once")]
    Repeated {
        /// The key.
        key: String,
        /// Its first value.
        first: String,
        /// Its second value.
        second: String,
    },
    /// A key the policy does not have.
    #[error("{policy} has no key `{key}`; its keys are {keys}")]
    UnknownKey {
        /// The policy kind.
        policy: String,
        /// The key.
        key: String,
        /// Its keys, comma-separated.
        keys: String,
    },
    /// A value of the wrong type, an unknown choice or out of range.
    #[error("{key}={value}: {expected}")]
    BadValue {
        /// The key.
        key: String,
        /// The value as given.
        value: String,
        /// What is accepted.
        expected: String,
    },
    /// A key that means nothing with another key's value.
    #[error("{key}={value} means nothing with {other}: {why}")]
    Meaningless {
        /// The key given.
        key: String,
        /// Its value.
        value: String,
        /// The setting it clashes with, as `key=value`.
        other: String,
        /// What to do instead.
        why: String,
    },
    /// A TOML file or preset table that does not parse, or lacks `policy`.
    #[error("{source_name}: {problem}")]
    Toml {
        /// The file or preset.
        source_name: String,
        /// What is wrong.
        problem: String,
    },
    /// A configuration file that cannot be read.
    #[error("reading {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        #[source]
        source: std::io::Error,
    },
}

/// On or off.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Switch {
    /// On.
    On,
    /// Off.
    Off,
}

impl Switch {
    /// Whether it is on.
    pub fn is_on(self) -> bool {
        self == Switch::On
    }
}

/// Where FFAN's flow comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum FlowSource {
    /// 3DFlowNet with the weights in the models folder.
    #[default]
    Net,
    /// The ground truth `goal − observation` per particle (privileged).
    Gt,
    /// CorrNet on the camera's visible cloud, to the goal cloud `goal` names
    /// ([`crate::ffan::visible`]): no particles, no mesh.
    Corrnet,
}

/// The goal cloud CorrNet's flow runs to (`flow = "corrnet"` only).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum GoalCloud {
    /// Every particle of the goal as an unordered cloud, without ids, as the thesis gives it
    /// (privileged: [`Privilege::CompleteGoal`]).
    #[default]
    Complete,
    /// What the camera sees of the goal ([`clothcorr_tasks::Observation::goal_view`]).
    Visible,
}

/// Where FFAN's picks come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum PickSource {
    /// 3DPickNet1/2 when their weights are in the models folder, else the flow rule.
    #[default]
    Auto,
    /// 3DPickNet1/2 (an error without their weights).
    Net,
    /// The flow rule `oracle-flow` uses: the longest flow and a far second.
    Rule,
    /// The pick bank: the training examples nearest the estimated goal (a retrieval method).
    Bank,
}

/// FFAN's second pass after alignment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum SecondPass {
    /// The first pass' nets again (the thesis).
    #[default]
    Same,
    /// The nets trained on aligned goals (`flownet_aligned`, `picknet{1,2}_aligned`).
    Aligned,
}

/// A refinement of the final flow against the goal cloud.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Refine {
    /// None.
    #[default]
    Off,
    /// Multi-part rigid ICP of the flow's parts onto the goal ([`crate::ffan::refine`]).
    Parts,
}

/// Which of the towel's symmetries an average runs over.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum SymmetryAverage {
    /// No average.
    #[default]
    Off,
    /// The grid symmetries that map the mesh onto itself (4).
    Mesh,
    /// Every grid symmetry (8 for a square towel).
    Grid,
}

/// Where a second arm picks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum SecondPick {
    /// PickNet2's choice.
    #[default]
    Net,
    /// The longest flow a third of the towel from the first pick.
    Flow,
}

/// Where the pick bank's places come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum BankPlace {
    /// The places of the nearest examples, averaged.
    #[default]
    Examples,
    /// Pick + estimated flow at the pick.
    Flow,
}

/// How the pick bank judges an example's goal shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum BankFit {
    /// Where it lies.
    #[default]
    Fixed,
    /// After a planar ICP onto the goal cloud.
    Rigid,
}

/// A setting that is either a number or a word for "not set": `auto` when `AUTO` (a threshold
/// the policy picks itself), else `off`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Or<T, const AUTO: bool> {
    /// Not set: the word.
    #[default]
    Unset,
    /// A number.
    Value(T),
}

impl<T: Copy, const AUTO: bool> Or<T, AUTO> {
    /// The number, if set.
    pub fn get(self) -> Option<T> {
        match self {
            Or::Unset => None,
            Or::Value(v) => Some(v),
        }
    }
}

impl<T: Serialize, const AUTO: bool> Serialize for Or<T, AUTO> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Or::Unset => s.serialize_str(if AUTO { "auto" } else { "off" }),
            Or::Value(v) => v.serialize(s),
        }
    }
}

impl<'de, T: Deserialize<'de>, const AUTO: bool> Deserialize<'de> for Or<T, AUTO> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Raw<T> {
            Word(String),
            Value(T),
        }
        let word = if AUTO { "auto" } else { "off" };
        let expected = || format!("expected a number or {word}");
        match Raw::<T>::deserialize(d).map_err(|_| serde::de::Error::custom(expected()))? {
            Raw::Word(w) if w == word => Ok(Or::Unset),
            Raw::Word(_) => Err(serde::de::Error::custom(expected())),
            Raw::Value(v) => Ok(Or::Value(v)),
        }
    }
}

/// FabricFlowAlignNet's options (`policy = "ffan"`); the key names are the compact label's.
///
/// FFAN on 3DFlowNet or the true flow runs on the simulator's particles and mesh graph:
/// **privileged** in every such setting ([`FfanConfig::privileges`]). `flow = "corrnet"` runs on
/// the camera's visible cloud instead, privileged only with `goal = "complete"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct FfanConfig {
    /// Where the flow comes from: `net` (3DFlowNet), `gt` (the ground truth, privileged) or
    /// `corrnet` (CorrNet on the camera's visible cloud).
    pub flow: FlowSource,
    /// The goal cloud of `flow = "corrnet"`: `complete` (every particle without ids, the
    /// thesis; privileged) or `visible` (the camera's view of the goal).
    pub goal: GoalCloud,
    /// CorrNet's weights for `flow = "corrnet"`: a path relative to the models folder
    /// ([`crate::ffan::net::models_dir`]), or absolute.
    pub corrnet_weights: String,
    /// Passes of iterative flow estimation K, 1–16 (1: chosen on the validation flow error;
    /// the thesis used 3).
    pub iters: u32,
    /// Align the goal by RANSAC on the flow (`on`) or act in the goal's frame as it is (`off`).
    pub align: Switch,
    /// Where the picks come from: `auto` (pick nets if their weights exist), `net`, `rule`, or
    /// `bank` (the training examples nearest the estimated goal: a retrieval method).
    pub picks: PickSource,
    /// The second pass after alignment: `same` nets (the thesis) or the `aligned`-goal nets.
    pub pass2: SecondPass,
    /// Average the flow over the towel's symmetries: `off`, `mesh` (4), `grid` (8).
    pub sym: SymmetryAverage,
    /// Sharpen the final flow against the goal cloud: `off` or `parts` (multi-part ICP).
    pub refine: Refine,
    /// Keep the goal where it is when RANSAC would move the towel by at most this, mm (0–100;
    /// 0: always align).
    pub snap: f32,
    /// PickNet2's threshold for a second arm, 0–1.01 (`auto`: 0.2 for a sigmoid net, 0.5 for a
    /// softmax one; above 1: never two arms). Pick nets only.
    pub second: Or<f32, true>,
    /// Where a second arm picks: `net` (PickNet2) or `flow` (the longest flow a third of the
    /// towel away). Pick nets only.
    pub second_pick: SecondPick,
    /// Average the pick nets' scores over the towel's symmetries: `off`, `mesh`, `grid`. Pick
    /// nets only.
    pub pick_sym: SymmetryAverage,
    /// Pick-net pairs averaged, 1–8 (pair k ≥ 2 from the `_mK` files). Pick nets only.
    pub members: u32,
    /// Simulated lookahead: try N first picks × (one arm + N second arms) in the simulator and
    /// keep the one that lands nearest observation + flow (1–8, or `off`). **Privileged**: the
    /// true dynamics.
    pub look: Or<u32, false>,
    /// The bank's examples that vote on the picks, 1–256. `picks = "bank"` only.
    pub bank_k: u32,
    /// Weight of the goal-shape term in the bank's ranking, 0–100. `picks = "bank"` only.
    pub bank_shape: f32,
    /// The bank's shortlist by descriptor, 1–65536. `picks = "bank"` only.
    pub bank_list: u32,
    /// Where the bank's places come from: `examples` or `flow`. `picks = "bank"` only.
    pub bank_place: BankPlace,
    /// How the bank judges a shape: `fixed` or `rigid` (planar ICP first). `picks = "bank"`
    /// only.
    pub bank_fit: BankFit,
    /// Try every turn of every bank example (`on`) for goals turned beyond what RANSAC
    /// recovers. `picks = "bank"` only.
    pub bank_turn: Switch,
}

impl Default for FfanConfig {
    fn default() -> Self {
        Self {
            flow: FlowSource::Net,
            goal: GoalCloud::Complete,
            corrnet_weights: crate::ffan::visible::CORRNET_FILE.to_owned(),
            iters: 1,
            align: Switch::On,
            picks: PickSource::Auto,
            pass2: SecondPass::Same,
            sym: SymmetryAverage::Off,
            refine: Refine::Off,
            snap: 0.0,
            second: Or::Unset,
            second_pick: SecondPick::Net,
            pick_sym: SymmetryAverage::Off,
            members: 1,
            look: Or::Unset,
            bank_k: 4,
            bank_shape: 30.0,
            bank_list: 4096,
            bank_place: BankPlace::Examples,
            bank_fit: BankFit::Fixed,
            bank_turn: Switch::Off,
        }
    }
}

/// The order of `ffan`'s keys in its compact label (fixed, so that a configuration has one label;
/// a key not listed follows in alphabetical order).
const FFAN_LABEL_ORDER: [&str; 21] = [
    "flow",
    "goal",
    "corrnet-weights",
    "iters",
    "align",
    "picks",
    "pass2",
    "sym",
    "bank-k",
    "bank-shape",
    "bank-list",
    "bank-place",
    "bank-fit",
    "bank-turn",
    "refine",
    "snap",
    "second",
    "look",
    "second-pick",
    "pick-sym",
    "members",
];

/// The keys that are the pick nets' alone.
const PICK_NET_KEYS: [&str; 4] = ["second", "second-pick", "pick-sym", "members"];
/// The keys that are the pick bank's alone.
const BANK_KEYS: [&str; 6] =
    ["bank-k", "bank-shape", "bank-list", "bank-place", "bank-fit", "bank-turn"];

impl FfanConfig {
    /// The `ffan` configuration a preset, TOML file or compact label names ([`resolve`]).
    pub fn resolve(name: &str) -> Result<Self, ConfigError> {
        match resolve(name, &[])?.config {
            PolicyConfig::Ffan(c) => Ok(c),
            other => Err(ConfigError::BadValue {
                key: "policy".into(),
                value: other.kind().into(),
                expected: format!("`{name}` names no ffan configuration"),
            }),
        }
    }

    /// Checks the ranges, and that no key set away from its default is meaningless with the
    /// others (a key at its default asks for nothing, so `policy show`'s full listing reads
    /// back).
    pub fn validate(&self) -> Result<(), ConfigError> {
        fn range<T: PartialOrd + fmt::Display + Copy>(
            key: &str,
            v: T,
            lo: T,
            hi: T,
            what: &str,
        ) -> Result<(), ConfigError> {
            // `!(a <= b)` so that NaN fails.
            if !(lo <= v && v <= hi) {
                return Err(ConfigError::BadValue {
                    key: key.into(),
                    value: v.to_string(),
                    expected: format!("pass {what} from {lo} to {hi}"),
                });
            }
            Ok(())
        }
        range("iters", self.iters, 1, 16, "a whole number")?;
        range("snap", self.snap, 0.0, 100.0, "a distance in mm")?;
        if let Some(p) = self.second.get() {
            range("second", p, 0.0, 1.01, "a threshold (above 1: never two arms)")?;
        }
        range("members", self.members, 1, 8, "a whole number")?;
        if let Some(n) = self.look.get() {
            range("look", n, 1, 8, "a whole number (or off)")?;
        }
        range("bank-k", self.bank_k, 1, 256, "a whole number")?;
        range("bank-shape", self.bank_shape, 0.0, 100.0, "a weight")?;
        range("bank-list", self.bank_list, 1, 65536, "a whole number")?;

        let table = self.to_table();
        let value_of = |key: &str| table.get(key).map(display_value).unwrap_or_default();
        let given: Vec<String> =
            changed_keys(self, &FFAN_LABEL_ORDER).into_iter().map(|(k, _)| k).collect();
        let meaningless = |key: &str, other: &str, why: &str| ConfigError::Meaningless {
            key: key.into(),
            value: value_of(key),
            other: other.into(),
            why: why.into(),
        };
        let picks = format!("picks={}", value_of("picks"));
        let corrnet = self.flow == FlowSource::Corrnet;
        if corrnet && self.corrnet_weights.trim().is_empty() {
            return Err(ConfigError::BadValue {
                key: "corrnet-weights".into(),
                value: self.corrnet_weights.clone(),
                expected: "pass a weights file (relative to the models folder, or absolute)".into(),
            });
        }
        for key in given {
            let key = key.as_str();
            if matches!(key, "goal" | "corrnet-weights") && !corrnet {
                return Err(meaningless(
                    key,
                    &format!("flow={}", value_of("flow")),
                    "it is a key of flow=corrnet's; set flow=corrnet or drop it",
                ));
            }
            if corrnet && let Some(why) = not_on_points(key, self) {
                return Err(meaningless(key, "flow=corrnet", why));
            }
            if BANK_KEYS.contains(&key) && self.picks != PickSource::Bank {
                return Err(meaningless(key, &picks, "the bank's keys go with picks=bank"));
            }
            if PICK_NET_KEYS.contains(&key)
                && matches!(self.picks, PickSource::Rule | PickSource::Bank)
            {
                return Err(meaningless(
                    key,
                    &picks,
                    "it is a pick-net option; use picks=net or auto, or drop it",
                ));
            }
            if matches!(key, "pass2" | "snap") && !self.align.is_on() {
                return Err(meaningless(
                    key,
                    "align=off",
                    "it acts on the alignment; drop it or set align=on",
                ));
            }
            if key == "pass2" && self.flow == FlowSource::Gt && self.pass2 == SecondPass::Aligned {
                return Err(meaningless(
                    key,
                    "flow=gt",
                    "the aligned-goal nets replace 3DFlowNet, which flow=gt does not run",
                ));
            }
        }
        Ok(())
    }

    /// What privileged information this setting uses.
    pub fn privileges(&self) -> Vec<Privilege> {
        if self.flow == FlowSource::Corrnet {
            // The camera's view, and with `goal=complete` the goal's every particle (no ids).
            return match self.goal {
                GoalCloud::Complete => vec![Privilege::CompleteGoal],
                GoalCloud::Visible => Vec::new(),
            };
        }
        // The clouds are the simulator's particles, labelled alike in observation and goal,
        // and 3DFlowNet and the pick nets run on the simulator's mesh graph.
        let mut p = vec![Privilege::FullState, Privilege::MeshGraph];
        if self.flow == FlowSource::Gt {
            p.push(Privilege::GroundTruthFlow);
        }
        if self.look.get().is_some() {
            p.push(Privilege::SimulatorLookahead);
        }
        p
    }

    /// The compact label: `ffan` and its keys that differ from the defaults, in
    /// [`FFAN_LABEL_ORDER`].
    pub fn label(&self) -> String {
        label_of("ffan", self, &FFAN_LABEL_ORDER)
    }

    fn to_table(&self) -> toml::Table {
        toml::Table::try_from(self).unwrap_or_default()
    }
}

/// Why `key`, set away from its default in `config`, cannot go with `flow=corrnet`, whose
/// points are a camera's: unlabelled, with no mesh and no simulator state behind them.
fn not_on_points(key: &str, config: &FfanConfig) -> Option<&'static str> {
    match key {
        "sym" => Some(
            "the symmetry average maps particles by the mesh's labelling, and a camera's points have none; drop it",
        ),
        "pick-sym" => Some(
            "the pick nets' symmetry average maps particles by the mesh's labelling, and a camera's points have none; drop it",
        ),
        "refine" => Some(
            "refine=parts splits the flow into the mesh's connected parts, and a camera gives no mesh; drop it",
        ),
        "picks" if config.picks == PickSource::Bank => {
            Some("the pick bank's examples are the mesh's particles; use picks=auto, net or rule")
        }
        "pass2" => Some("there is no aligned-goal CorrNet; drop it"),
        "look" => Some("lookahead simulates candidates from the simulator's full state; drop it"),
        "members" => Some("no ensemble of the visible-cloud pick nets is built; drop it"),
        _ => None,
    }
}

/// `oracle-flow`'s options: the ground-truth flow (privileged) and the flow rule's picks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct OracleFlowConfig {
    /// The second pick must be farther than this fraction of the towel's longer side from the
    /// first, 0–1.
    pub min_pick_separation: f32,
    /// One arm when the second pick's flow is shorter than this fraction of the first's, 0–1.
    pub second_arm_min_ratio: f32,
    /// No arm moves by less than this, m (0–0.3).
    pub min_flow_m: f32,
    /// Done once the mean flow is below this, m (0–0.3).
    pub done_mean_flow_m: f32,
}

impl Default for OracleFlowConfig {
    fn default() -> Self {
        let p = crate::OracleFlowParams::default();
        Self {
            min_pick_separation: p.min_pick_separation,
            second_arm_min_ratio: p.second_arm_min_ratio,
            min_flow_m: p.min_flow_m,
            done_mean_flow_m: p.done_mean_flow_m,
        }
    }
}

impl OracleFlowConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        for (key, v, hi) in [
            ("min-pick-separation", self.min_pick_separation, 1.0),
            ("second-arm-min-ratio", self.second_arm_min_ratio, 1.0),
            ("min-flow-m", self.min_flow_m, 0.3),
            ("done-mean-flow-m", self.done_mean_flow_m, 0.3),
        ] {
            if !(0.0..=hi).contains(&v) {
                return Err(ConfigError::BadValue {
                    key: key.into(),
                    value: v.to_string(),
                    expected: format!("pass a number from 0 to {hi}"),
                });
            }
        }
        Ok(())
    }

    /// The rule's parameters.
    pub fn params(&self) -> crate::OracleFlowParams {
        crate::OracleFlowParams {
            min_pick_separation: self.min_pick_separation,
            second_arm_min_ratio: self.second_arm_min_ratio,
            min_flow_m: self.min_flow_m,
            done_mean_flow_m: self.done_mean_flow_m,
        }
    }

    fn label(&self) -> String {
        let order =
            ["min-pick-separation", "second-arm-min-ratio", "min-flow-m", "done-mean-flow-m"];
        label_of("oracle-flow", self, &order)
    }
}

/// `oracle-replay` has no options: it replays the actions that made the goal (privileged).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OracleReplayConfig {}

/// `random` has no options: a seeded random pick-and-place, the floor.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RandomConfig {}

/// `hac`'s options: HAC-Cloth's hybrid actor-critic maps (thesis ch. 5) trained by `clothcorr
/// train hac` for one task and one goal input.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct HacConfig {
    /// What the policy was trained for: `fold` or `smooth`.
    pub task: crate::hac::HacTask,
    /// Its goal input: `gt` (privileged), `estimated`, `goal-points` or `none`.
    pub input: crate::hac::HacInput,
    /// The folder of `hac_{task}_{input}_{actor,critic}.safetensors`: relative to the models
    /// folder ([`crate::ffan::net::models_dir`]), or absolute; empty: the models folder.
    pub weights: String,
    /// CorrNet's weights for `input = "estimated"`, as `ffan`'s `corrnet-weights`.
    pub corrnet_weights: String,
}

impl Default for HacConfig {
    fn default() -> Self {
        Self {
            task: crate::hac::HacTask::Fold,
            input: crate::hac::HacInput::Gt,
            weights: String::new(),
            corrnet_weights: crate::ffan::visible::CORRNET_FILE.into(),
        }
    }
}

impl HacConfig {
    /// `hac:task=T,input=I` and the other keys that differ from their defaults: the task and
    /// the input always, since they name which policy it is.
    fn label(&self) -> String {
        let rest: Vec<String> = changed_keys(self, &["weights", "corrnet-weights"])
            .iter()
            .filter(|(k, _)| k.as_str() != "task" && k.as_str() != "input")
            .map(|(k, v)| format!("{k}={}", display_value(v)))
            .collect();
        let mut label = format!("hac:task={},input={}", self.task.name(), self.input.name());
        for part in rest {
            label.push(',');
            label.push_str(&part);
        }
        label
    }
}

/// One policy's whole configuration.
#[derive(Debug, Clone, PartialEq)]
pub enum PolicyConfig {
    /// FabricFlowAlignNet.
    Ffan(FfanConfig),
    /// HAC-Cloth.
    Hac(HacConfig),
    /// The ground-truth-flow oracle.
    OracleFlow(OracleFlowConfig),
    /// The replay of the goal's actions.
    OracleReplay(OracleReplayConfig),
    /// A seeded random policy.
    Random(RandomConfig),
}

impl PolicyConfig {
    /// The policy kind (`ffan`, `oracle-flow`, …).
    pub fn kind(&self) -> &'static str {
        match self {
            PolicyConfig::Ffan(_) => "ffan",
            PolicyConfig::Hac(_) => "hac",
            PolicyConfig::OracleFlow(_) => "oracle-flow",
            PolicyConfig::OracleReplay(_) => "oracle-replay",
            PolicyConfig::Random(_) => "random",
        }
    }

    /// The compact label: the kind and the keys that differ from its defaults. JSON files and
    /// tables call the policy by it.
    pub fn label(&self) -> String {
        match self {
            PolicyConfig::Ffan(c) => c.label(),
            PolicyConfig::Hac(c) => c.label(),
            PolicyConfig::OracleFlow(c) => c.label(),
            PolicyConfig::OracleReplay(_) | PolicyConfig::Random(_) => self.kind().to_owned(),
        }
    }

    /// What privileged information the policy uses (empty: only what a camera sees).
    pub fn privileges(&self) -> Vec<Privilege> {
        match self {
            PolicyConfig::Ffan(c) => c.privileges(),
            PolicyConfig::Hac(c) => c.input.privileges(),
            PolicyConfig::OracleFlow(_) => vec![Privilege::FullState, Privilege::GroundTruthFlow],
            PolicyConfig::OracleReplay(_) => vec![Privilege::GoalActions],
            // It picks a uniformly drawn particle where it lies.
            PolicyConfig::Random(_) => vec![Privilege::FullState],
        }
    }

    /// The whole configuration as a TOML table: `policy` and every key.
    pub fn to_table(&self) -> toml::Table {
        let mut table = match self {
            PolicyConfig::Ffan(c) => toml::Table::try_from(c),
            PolicyConfig::Hac(c) => toml::Table::try_from(c),
            PolicyConfig::OracleFlow(c) => toml::Table::try_from(c),
            PolicyConfig::OracleReplay(c) => toml::Table::try_from(c),
            PolicyConfig::Random(c) => toml::Table::try_from(c),
        }
        .unwrap_or_default();
        table.insert("policy".into(), toml::Value::String(self.kind().into()));
        table
    }

    /// The configuration as TOML text, `policy` first.
    pub fn to_toml(&self) -> String {
        let mut table = self.to_table();
        let kind = table.remove("policy");
        let mut out = String::new();
        if let Some(kind) = kind {
            out.push_str(&format!("policy = {kind}\n"));
        }
        out.push_str(&toml::to_string(&table).unwrap_or_default());
        out
    }

    /// The configuration of kind `kind` from the keys of `table`, checked.
    fn from_table(kind: &str, table: &toml::Table) -> Result<Self, ConfigError> {
        let config = match kind {
            "ffan" => PolicyConfig::Ffan(typed(kind, table)?),
            "hac" => PolicyConfig::Hac(typed(kind, table)?),
            "oracle-flow" => PolicyConfig::OracleFlow(typed(kind, table)?),
            "oracle-replay" => PolicyConfig::OracleReplay(typed(kind, table)?),
            "random" => PolicyConfig::Random(typed(kind, table)?),
            other => return Err(unknown(other)),
        };
        match &config {
            PolicyConfig::Ffan(c) => c.validate()?,
            PolicyConfig::OracleFlow(c) => c.validate()?,
            PolicyConfig::Hac(_) | PolicyConfig::OracleReplay(_) | PolicyConfig::Random(_) => {}
        }
        Ok(config)
    }
}

/// A resolved configuration and where it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct ResolvedPolicy {
    /// The configuration.
    pub config: PolicyConfig,
    /// The preset it started from, if any.
    pub preset: Option<String>,
}

/// One shipped preset.
#[derive(Debug, Clone)]
pub struct Preset {
    /// Its name (a contract: scripts call it).
    pub name: String,
    /// One line on what it is.
    pub description: String,
    /// Its keys, `policy` among them.
    pub table: toml::Table,
}

/// The shipped presets, in file order.
pub fn presets() -> Result<Vec<Preset>, ConfigError> {
    let bad = |problem: String| ConfigError::Toml { source_name: "presets.toml".into(), problem };
    let doc: toml::Table = PRESETS_TOML.parse().map_err(|e: toml::de::Error| bad(e.to_string()))?;
    // `toml::Table` keeps keys sorted; the file's order is the order presets are listed in.
    let order: Vec<&str> = PRESETS_TOML
        .lines()
        .filter_map(|l| l.trim().strip_prefix('[')?.strip_suffix(']'))
        .collect();
    let mut out = Vec::new();
    for name in order {
        let mut table = match doc.get(name) {
            Some(toml::Value::Table(t)) => t.clone(),
            _ => return Err(bad(format!("[{name}] is not a table"))),
        };
        let description = match table.remove("description") {
            Some(toml::Value::String(s)) => s,
            _ => return Err(bad(format!("[{name}] needs a description"))),
        };
        out.push(Preset { name: name.to_owned(), description, table });
    }
    Ok(out)
}

/// Resolves `name` (a preset, a `.toml` file, or a compact label) with the `overrides`
/// (`key=value`, as `--set` gives them) into a checked configuration.
pub fn resolve(name: &str, overrides: &[String]) -> Result<ResolvedPolicy, ConfigError> {
    let presets = presets()?;
    let (mut table, preset, source_name) = if name.ends_with(".toml") {
        let (table, preset) = read_file(Path::new(name), &presets)?;
        (table, preset, name.to_owned())
    } else if let Some(p) = presets.iter().find(|p| p.name == name) {
        (p.table.clone(), Some(p.name.clone()), format!("preset {name}"))
    } else {
        let (kind, rest) = name.split_once(':').unwrap_or((name, ""));
        if !POLICY_KINDS.contains(&kind) {
            return Err(unknown(name));
        }
        let mut table = toml::Table::new();
        table.insert("policy".into(), toml::Value::String(kind.into()));
        let items: Vec<String> =
            rest.split(',').filter(|s| !s.is_empty()).map(str::to_owned).collect();
        set_all(&mut table, &items, &mut BTreeMap::new())?;
        (table, None, name.to_owned())
    };
    set_all(&mut table, overrides, &mut BTreeMap::new())?;
    let kind = match table.remove("policy") {
        Some(toml::Value::String(k)) => k,
        _ => {
            return Err(ConfigError::Toml {
                source_name,
                problem: format!(
                    "needs `policy = \"KIND\"` (one of {}) or `preset = \"NAME\"`",
                    POLICY_KINDS.join(", ")
                ),
            });
        }
    };
    let config = PolicyConfig::from_table(&kind, &table)?;
    Ok(ResolvedPolicy { config, preset })
}

/// A configuration file: its table, with `preset = "NAME"` expanded to that preset's keys
/// under the file's own.
fn read_file(
    path: &Path,
    presets: &[Preset],
) -> Result<(toml::Table, Option<String>), ConfigError> {
    let source_name = path.display().to_string();
    let text = std::fs::read_to_string(path)
        .map_err(|source| ConfigError::Io { path: source_name.clone(), source })?;
    let mut table: toml::Table = text.parse().map_err(|e: toml::de::Error| ConfigError::Toml {
        source_name: source_name.clone(),
        problem: e.to_string(),
    })?;
    let preset = match table.remove("preset") {
        None => None,
        Some(toml::Value::String(name)) => {
            let p = presets.iter().find(|p| p.name == name).ok_or_else(|| unknown(&name))?;
            let mut merged = p.table.clone();
            merged.extend(table);
            table = merged;
            Some(name)
        }
        Some(other) => {
            return Err(ConfigError::Toml {
                source_name,
                problem: format!("preset = {other}: expected a preset's name as a string"),
            });
        }
    };
    Ok((table, preset))
}

/// Applies `key=value` items to `table`; a key given twice among them is an error.
fn set_all(
    table: &mut toml::Table,
    items: &[String],
    seen: &mut BTreeMap<String, String>,
) -> Result<(), ConfigError> {
    for item in items {
        let (key, value) =
            item.split_once('=').ok_or_else(|| ConfigError::NotKeyValue { item: item.clone() })?;
        if key == "policy" || key == "preset" {
            return Err(ConfigError::BadValue {
                key: key.into(),
                value: value.into(),
                expected: "the policy is chosen by --policy, not --set".into(),
            });
        }
        if let Some(first) = seen.insert(key.to_owned(), value.to_owned()) {
            return Err(ConfigError::Repeated {
                key: key.into(),
                first: format!("{key}={first}"),
                second: format!("{key}={value}"),
            });
        }
        table.insert(key.to_owned(), scalar(value));
    }
    Ok(())
}

/// A command-line value as TOML: a number or boolean where it reads as one, else a string.
fn scalar(value: &str) -> toml::Value {
    match format!("v = {value}").parse::<toml::Table>() {
        Ok(mut t) => match t.remove("v") {
            Some(
                v @ (toml::Value::Integer(_) | toml::Value::Float(_) | toml::Value::Boolean(_)),
            ) => v,
            _ => toml::Value::String(value.to_owned()),
        },
        Err(_) => toml::Value::String(value.to_owned()),
    }
}

/// `table`'s keys as the config `T`, with each bad key named: unknown keys list the known ones,
/// and a bad value is found by reading the keys one at a time.
fn typed<T>(kind: &str, table: &toml::Table) -> Result<T, ConfigError>
where
    T: for<'de> Deserialize<'de> + Serialize + Default,
{
    let known: Vec<String> = toml::Table::try_from(T::default())
        .map(|t| t.keys().cloned().collect())
        .unwrap_or_default();
    if let Some(key) = table.keys().find(|k| !known.contains(k)) {
        return Err(ConfigError::UnknownKey {
            policy: kind.into(),
            key: key.clone(),
            keys: if known.is_empty() { "none".into() } else { known.join(", ") },
        });
    }
    for (key, value) in table {
        let mut one = toml::Table::new();
        one.insert(key.clone(), value.clone());
        if let Err(e) = T::deserialize(toml::Value::Table(one)) {
            return Err(ConfigError::BadValue {
                key: key.clone(),
                value: display_value(value),
                // toml appends "in `key`", which the message names already.
                expected: e.to_string().lines().next().unwrap_or_default().trim().to_owned(),
            });
        }
    }
    T::deserialize(toml::Value::Table(table.clone()))
        .map_err(|e| ConfigError::Toml { source_name: kind.into(), problem: e.to_string() })
}

/// A value as the compact label writes it: strings bare, numbers as Rust prints them.
fn display_value(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        toml::Value::Float(f) => format!("{}", *f as f32),
        other => other.to_string(),
    }
}

/// The keys of `config` whose values differ from `T::default()`'s, with their values: those
/// in `order` first, in that order, then the rest alphabetically.
fn changed_keys<T: Serialize + Default>(config: &T, order: &[&str]) -> Vec<(String, toml::Value)> {
    let table = toml::Table::try_from(config).unwrap_or_default();
    let defaults = toml::Table::try_from(T::default()).unwrap_or_default();
    let rank = |k: &str| order.iter().position(|o| *o == k).unwrap_or(order.len());
    let mut changed: Vec<(String, toml::Value)> =
        table.into_iter().filter(|(k, v)| defaults.get(k) != Some(v)).collect();
    // A stable sort keeps the table's alphabetical order among keys of equal rank.
    changed.sort_by_key(|(k, _)| rank(k));
    changed
}

/// `kind` and the changed keys as `key=value` items: the compact label.
fn label_of<T: Serialize + Default>(kind: &str, config: &T, order: &[&str]) -> String {
    let parts: Vec<String> = changed_keys(config, order)
        .iter()
        .map(|(k, v)| format!("{k}={}", display_value(v)))
        .collect();
    if parts.is_empty() { kind.to_owned() } else { format!("{kind}:{}", parts.join(",")) }
}

fn unknown(name: &str) -> ConfigError {
    let presets = presets().map(|p| p.into_iter().map(|p| p.name).collect::<Vec<_>>());
    ConfigError::Unknown {
        name: name.into(),
        presets: presets.map(|p| p.join(", ")).unwrap_or_default(),
        kinds: POLICY_KINDS.join(", "),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ffan(label: &str) -> FfanConfig {
        match resolve(label, &[]).unwrap().config {
            PolicyConfig::Ffan(c) => c,
            other => panic!("{label} resolved to {other:?}"),
        }
    }

    #[test]
    fn labels_round_trip() {
        assert_eq!(ffan("ffan"), FfanConfig::default());
        for label in [
            "ffan:flow=gt,iters=3,align=off",
            "ffan:sym=mesh,refine=parts",
            "ffan:pass2=aligned,snap=15,second=0.8",
            "ffan:look=3,second-pick=flow",
            "ffan:sym=mesh,pick-sym=grid",
            "ffan:picks=bank,pass2=aligned,bank-k=2,bank-place=flow",
            "ffan:picks=bank,bank-shape=0,bank-list=64,bank-fit=rigid,bank-turn=on",
            "ffan:picks=net,members=3",
            "ffan:flow=corrnet,goal=visible,picks=rule",
            "ffan:flow=corrnet,corrnet-weights=/runs/c.safetensors,iters=2,snap=20,second=0.4",
        ] {
            let c = ffan(label);
            assert_eq!(c.label(), label, "{label} is its own canonical label");
            assert_eq!(ffan(&c.label()), c);
        }
        let c = ffan("ffan:flow=gt,iters=3,align=off");
        assert_eq!((c.flow, c.iters, c.align), (FlowSource::Gt, 3, Switch::Off));
        let c = ffan("ffan:pass2=aligned,second=0.8,snap=15");
        assert_eq!((c.second, c.snap), (Or::Value(0.8), 15.0));
        // The label's order is fixed, whatever order the keys came in.
        assert_eq!(
            ffan("ffan:pass2=aligned,snap=50,picks=bank").label(),
            "ffan:picks=bank,pass2=aligned,snap=50"
        );
        // A key set to its default leaves the label.
        assert_eq!(ffan("ffan:iters=1,pass2=same").label(), "ffan");
        let oracle = resolve("oracle-flow:min-flow-m=0.02,min-pick-separation=0.5", &[]).unwrap();
        assert_eq!(oracle.config.label(), "oracle-flow:min-pick-separation=0.5,min-flow-m=0.02");
    }

    #[test]
    fn presets_resolve_and_are_contracts() {
        let names: Vec<String> = presets().unwrap().into_iter().map(|p| p.name).collect();
        for name in [
            "ffan",
            "ffan-best",
            "ffan-corrnet",
            "hac-fold-gt",
            "hac-fold-estimated",
            "hac-fold-goal-points",
            "hac-smooth-gt",
            "hac-smooth-estimated",
            "hac-smooth-goal-points",
            "hac-smooth-none",
            "oracle-flow",
            "oracle-replay",
            "random",
        ] {
            assert!(names.iter().any(|n| n == name), "preset {name} is shipped");
        }
        for name in &names {
            let r = resolve(name, &[]).unwrap();
            assert_eq!(r.preset.as_deref(), Some(name.as_str()));
            // The label names the same configuration as the preset.
            assert_eq!(resolve(&r.config.label(), &[]).unwrap().config, r.config, "{name}");
        }
        assert_eq!(
            resolve("ffan-best", &[]).unwrap().config.label(),
            "ffan:picks=bank,pass2=aligned,snap=50"
        );
        assert_eq!(resolve("ffan", &[]).unwrap().config.label(), "ffan");
    }

    #[test]
    fn overrides_apply_once_each() {
        let r = resolve("ffan-best", &["bank-k=8".into(), "snap=25".into()]).unwrap();
        assert_eq!(r.config.label(), "ffan:picks=bank,pass2=aligned,bank-k=8,snap=25");
        let e = resolve("ffan", &["iters=2".into(), "iters=3".into()]).unwrap_err();
        assert!(matches!(e, ConfigError::Repeated { .. }), "{e}");
        let e = resolve("ffan:look=3,look=off", &[]).unwrap_err();
        assert!(e.to_string().contains("look is given twice"), "{e}");
        assert!(resolve("ffan", &["policy=random".into()]).is_err());
    }

    #[test]
    fn bad_values_name_the_key_the_value_and_the_choices() {
        let msg = |label: &str| resolve(label, &[]).unwrap_err().to_string();
        let m = msg("ffan:picks=bank,bank-place=air");
        assert!(
            m.contains("bank-place=air") && m.contains("examples") && m.contains("flow"),
            "{m}"
        );
        let m = msg("ffan:iters=0");
        assert!(m.contains("iters=0") && m.contains("from 1 to 16"), "{m}");
        let m = msg("ffan:colour=red");
        assert!(m.contains("`colour`") && m.contains("bank-turn"), "{m}");
        let m = msg("ffan:bank-k=2");
        assert!(m.contains("bank-k=2") && m.contains("picks=auto"), "{m}");
        let m = msg("ffan:picks=rule,members=2");
        assert!(m.contains("members=2") && m.contains("pick-net option"), "{m}");
        let m = msg("ffan:align=off,snap=50");
        assert!(m.contains("snap=50") && m.contains("align=off"), "{m}");
        let m = msg("ffanx");
        assert!(m.contains("ffan-best") && m.contains("policy list"), "{m}");
        for bad in [
            "ffan:picks=bank,bank-k=0",
            "ffan:picks=bank,bank-shape=-1",
            "ffan:picks=bank,bank-list=lots",
            "ffan:picks=bank,bank-turn=maybe",
            "ffan:bank-turn=on",
            "ffan:flow=magic",
            "ffan:align",
            "ffan:iters=lots",
            "ffan:sym=all",
            "ffan:pass2=other",
            "ffan:second=-1",
            "ffan:snap=-3",
            "ffan:snap=120",
            "ffan:second=NaN",
            "ffan:look=0",
            "ffan:look=9",
            "ffan:second-pick=corner",
            "ffan:pick-sym=all",
            "ffan:flow=gt,pass2=aligned",
            "oracle-flow:flow=gt",
            "random:seed=3",
            "oracle-flow:min-flow-m=-1",
        ] {
            assert!(resolve(bad, &[]).is_err(), "{bad}");
        }
    }

    #[test]
    fn files_name_a_policy_or_a_preset() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("mine.toml");
        let p = path.to_str().unwrap();
        std::fs::write(&path, "preset = \"ffan-best\"\nbank-k = 8\n").unwrap();
        let r = resolve(p, &[]).unwrap();
        assert_eq!(r.preset.as_deref(), Some("ffan-best"));
        assert_eq!(r.config.label(), "ffan:picks=bank,pass2=aligned,bank-k=8,snap=50");
        std::fs::write(&path, "policy = \"ffan\"\nflow = \"gt\"\n").unwrap();
        assert_eq!(resolve(p, &[]).unwrap().config.label(), "ffan:flow=gt");
        // `policy show`'s TOML reads back as the same configuration.
        let shown = resolve("ffan-turn", &["look=2".into()]).unwrap().config;
        std::fs::write(&path, shown.to_toml()).unwrap();
        assert_eq!(resolve(p, &[]).unwrap().config, shown);
        for (text, needle) in [
            ("flow = \"gt\"\n", "policy = \"KIND\""),
            ("policy = \"ffan\"\nsnap = \"far\"\n", "snap=far"),
            ("policy = \"ffan\"\nsnap = [1\n", "mine.toml"),
            ("preset = \"nope\"\n", "no preset or policy called `nope`"),
        ] {
            std::fs::write(&path, text).unwrap();
            let m = resolve(p, &[]).unwrap_err().to_string();
            assert!(m.contains(needle), "{text:?}: {m}");
        }
        let m = resolve("missing.toml", &[]).unwrap_err().to_string();
        assert!(m.contains("reading missing.toml"), "{m}");
    }

    #[test]
    fn privileges_follow_the_keys() {
        let p = |label: &str| resolve(label, &[]).unwrap().config.privileges();
        assert_eq!(p("ffan"), vec![Privilege::FullState, Privilege::MeshGraph]);
        assert!(p("ffan-gt").contains(&Privilege::GroundTruthFlow));
        assert!(p("ffan:look=3").contains(&Privilege::SimulatorLookahead));
        assert!(!p("ffan").contains(&Privilege::SimulatorLookahead));
        assert_eq!(p("oracle-replay"), vec![Privilege::GoalActions]);
        // On the camera's points: the goal's complete cloud is the only privilege, and a
        // visible goal has none.
        assert_eq!(p("ffan-corrnet"), vec![Privilege::CompleteGoal]);
        assert_eq!(p("ffan:flow=corrnet,goal=visible"), Vec::<Privilege>::new());
        assert_eq!(p("ffan:flow=corrnet,goal=visible,picks=rule,iters=2"), Vec::<Privilege>::new());
    }

    #[test]
    fn flow_corrnet_refuses_what_needs_particles_or_the_mesh() {
        let msg = |label: &str| resolve(label, &[]).unwrap_err().to_string();
        for (label, key) in [
            ("ffan:flow=corrnet,sym=mesh", "sym=mesh"),
            ("ffan:flow=corrnet,refine=parts", "refine=parts"),
            ("ffan:flow=corrnet,picks=bank", "picks=bank"),
            ("ffan:flow=corrnet,pass2=aligned", "pass2=aligned"),
            ("ffan:flow=corrnet,look=3", "look=3"),
            ("ffan:flow=corrnet,pick-sym=grid", "pick-sym=grid"),
            ("ffan:flow=corrnet,members=2", "members=2"),
        ] {
            let m = msg(label);
            assert!(m.contains(key) && m.contains("flow=corrnet"), "{label}: {m}");
        }
        assert!(msg("ffan:flow=corrnet,refine=parts").contains("mesh"));
        assert!(msg("ffan:flow=corrnet,look=2").contains("full state"));
        // The keys of flow=corrnet mean nothing with another flow.
        let m = msg("ffan:goal=visible");
        assert!(m.contains("goal=visible") && m.contains("flow=net"), "{m}");
        let m = msg("ffan:flow=gt,corrnet-weights=c.safetensors");
        assert!(m.contains("corrnet-weights") && m.contains("flow=gt"), "{m}");
        let m = msg("ffan:flow=corrnet,corrnet-weights=");
        assert!(m.contains("corrnet-weights") && m.contains("weights file"), "{m}");
        assert!(msg("ffan:flow=corrnet,goal=all").contains("complete"));
        // What works on points is accepted.
        for ok in [
            "ffan-corrnet",
            "ffan:flow=corrnet,iters=3,snap=50",
            "ffan:flow=corrnet,align=off",
            "ffan:flow=corrnet,picks=net,second=0.7,second-pick=flow",
        ] {
            assert!(resolve(ok, &[]).is_ok(), "{ok}");
        }
        let c = ffan("ffan-corrnet");
        assert_eq!(
            (c.flow, c.goal, c.picks),
            (FlowSource::Corrnet, GoalCloud::Complete, PickSource::Net)
        );
        assert_eq!(c.corrnet_weights, "corrnet_visible_400.safetensors");
    }
}
