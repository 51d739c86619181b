//! Run configuration: one TOML file holds every parameter; `--set key=value` overrides any of
//! them. Unknown keys and wrong types are refused with the key and the file named, and every
//! value is range-checked before any work starts.

use crate::abap::bap::Uninformed;
use crate::abap::history::MAX_CAPACITY;
use crate::abap::key::Metric;
use crate::error::{Error, Result};
use crate::model::team::SensingKind;
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    Caql,
    NoCoord,
    Greedy,
    Central,
    Qmdp,
}

impl Method {
    pub const ALL: [Method; 5] = [
        Method::Caql,
        Method::NoCoord,
        Method::Greedy,
        Method::Central,
        Method::Qmdp,
    ];
    pub fn name(self) -> &'static str {
        match self {
            Method::Caql => "caql",
            Method::NoCoord => "no-coord",
            Method::Greedy => "greedy",
            Method::Central => "central",
            Method::Qmdp => "qmdp",
        }
    }
    pub fn parse(s: &str) -> Option<Method> {
        Method::ALL.into_iter().find(|m| m.name() == s)
    }
}

/// How one robot of a decentralised team picks its own action from the common D_t
/// (docs/model.md, "Mixed teams"). The belief and theta stay common whatever the rules.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Rule {
    /// ABAP on the history of joint plays.
    Caql,
    /// Its own part of a uniformly drawn member of D_t.
    NoCoord,
    /// Its own part of a uniformly drawn maximiser of Q.
    Greedy,
    /// A scripted convention: its own part of the lowest-numbered member of D_t.
    Fixed,
    /// Its own part of its own favourite member of D_t, the one of highest Q, ties to the
    /// highest-numbered (`fixed`'s order reversed); it never gives way to a teammate.
    Stubborn,
    /// Uniform over its own actions, whatever D_t holds.
    Random,
}

impl Rule {
    pub const ALL: [Rule; 6] = [
        Rule::Caql,
        Rule::NoCoord,
        Rule::Greedy,
        Rule::Fixed,
        Rule::Stubborn,
        Rule::Random,
    ];
    pub fn name(self) -> &'static str {
        match self {
            Rule::Caql => "caql",
            Rule::NoCoord => "no-coord",
            Rule::Greedy => "greedy",
            Rule::Fixed => "fixed",
            Rule::Stubborn => "stubborn",
            Rule::Random => "random",
        }
    }
    pub fn parse(s: &str) -> Option<Rule> {
        Rule::ALL.into_iter().find(|r| r.name() == s)
    }
    /// The names, for error messages.
    pub fn known() -> String {
        Rule::ALL.map(Rule::name).join(", ")
    }
}

/// How a team picks its joint action: one method for every robot (Central and QMDP are one
/// controller), or a rule per robot.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Team {
    All(Method),
    Rules(Vec<Rule>),
}

impl Team {
    /// `caql`, `central`, ... or the rules joined by `+` (`caql+fixed`).
    pub fn name(&self) -> String {
        match self {
            Team::All(m) => m.name().to_string(),
            Team::Rules(r) => r.iter().map(|r| r.name()).collect::<Vec<_>>().join("+"),
        }
    }
    pub fn parse(s: &str) -> Option<Team> {
        if let Some(m) = Method::parse(s) {
            return Some(Team::All(m));
        }
        s.split('+')
            .map(Rule::parse)
            .collect::<Option<Vec<_>>>()
            .map(Team::Rules)
    }
    /// One controller picks the whole joint action (Central, QMDP).
    pub fn joint(&self) -> bool {
        matches!(self, Team::All(Method::Central | Method::Qmdp))
    }
    /// Robot `i`'s rule; a joint controller's robots have none.
    pub fn rule(&self, i: usize) -> Option<Rule> {
        match self {
            Team::All(Method::Caql) => Some(Rule::Caql),
            Team::All(Method::NoCoord) => Some(Rule::NoCoord),
            Team::All(Method::Greedy) => Some(Rule::Greedy),
            Team::All(_) => None,
            Team::Rules(r) => r.get(i).copied(),
        }
    }
    /// Some robot plays ABAP, so the team keeps a history of joint plays.
    pub fn uses_history(&self) -> bool {
        match self {
            Team::All(m) => *m == Method::Caql,
            Team::Rules(r) => r.contains(&Rule::Caql),
        }
    }
    pub fn is_qmdp(&self) -> bool {
        *self == Team::All(Method::Qmdp)
    }
}

impl From<Method> for Team {
    fn from(m: Method) -> Team {
        Team::All(m)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Form {
    SemiGradient,
    SoftAggregation,
}

/// What the step size alpha counts (the paper leaves its schedule to us; docs/model.md, "Step sizes").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AlphaBy {
    /// One step size per step: `alpha0 (1 + t / alpha_scale)^(-alpha_power)`, t the
    /// transitions so far.
    Transitions,
    /// One per entry of theta: `alpha0 (1 + n / alpha_visits_scale)^(-alpha_power)`, n the
    /// belief mass that entry has been updated with. A rarely visited joint state keeps
    /// learning at the rate a common one had early on.
    Visits,
}

/// Where theta starts (see `learn::init`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Init {
    /// Every entry `learn.theta0`.
    Constant,
    /// The team game without the interaction between robots, solved (see `learn::init`).
    Relaxed,
    /// Each robot alone: `R_goal * min_i Q_i(x_i, u_i)` (see `learn::init`).
    Solo,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GameConfig {
    /// A scenario id (isr mit pentagon cit suny cmu) or a path to a map file.
    pub scenario: String,
    pub robots: usize,
    pub sensing: SensingKind,
    pub p_cell: f64,
    pub p_dir: f64,
    pub gamma: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LearnConfig {
    pub method: Method,
    pub form: Form,
    /// Learning transitions in all (each step advances every environment once).
    pub transitions: u64,
    pub envs: usize,
    pub seed: u64,
    /// `alpha = alpha0 (1 + c / scale)^(-alpha_power)`, power in (0.5, 1]: c counts
    /// transitions (`alpha_by = "transitions"`, scale `alpha_scale`) or each entry's visits
    /// (`"visits"`, scale `alpha_visits_scale`).
    pub alpha0: f64,
    pub alpha_scale: f64,
    pub alpha_power: f64,
    #[serde(default = "default_alpha_by")]
    pub alpha_by: AlphaBy,
    #[serde(default = "default_alpha_visits_scale")]
    pub alpha_visits_scale: f64,
    /// Every entry of theta at the start when `init = "constant"` (the paper does not say; 0 is
    /// pessimistic here, since collisions cost and only the goal pays).
    pub theta0: f64,
    /// `relaxed`, `solo` or `constant` (see `learn::init`).
    pub init: Init,
    /// `eps_t = eps0 / (1 + t / eps_scale)` (GLIE: sums to infinity, tends to 0).
    pub eps0: f64,
    pub eps_scale: f64,
    /// `tau_t = tau0 / (1 + t / tau_scale)` (Boltzmann temperature of exploration).
    pub tau0: f64,
    pub tau_scale: f64,
    /// `delta_t = delta0 (1 + t / delta_scale)^(-delta_power)`.
    pub delta0: f64,
    pub delta_scale: f64,
    /// Below 1/2, so that `sqrt(log log t / t) / delta_t -> 0` (docs/model.md, "The virtual game").
    #[serde(default = "default_delta_power")]
    pub delta_power: f64,
    /// Learning-curve rows every this many transitions.
    pub log_every: u64,
    /// Steps after which a learning episode without the goal restarts from the start
    /// configuration (0: only the goal restarts it, as in the paper's text). A time limit, not a
    /// terminal state: without it a team that wanders into a trap learns nothing else.
    pub episode_limit: u64,
    /// Transitions between checkpoints (0: only on Ctrl-C).
    pub checkpoint_every: u64,
    /// Whether the initial belief has its own row of Q-values beside theta (docs/model.md,
    /// "The first move"; `learn::initial_row`). Off: the paper's linear model alone.
    #[serde(default)]
    pub initial_row: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AbapConfig {
    pub m: usize,
    pub k: usize,
    pub history: usize,
    pub metric: Metric,
    /// BAP's play when no sample can be completed into D (`any` or `own-part-of-d`).
    #[serde(default = "default_uninformed")]
    pub uninformed: Uninformed,
    /// How environments that ask with one key in one step see each other's plays.
    #[serde(default)]
    pub same_key: SameKey,
    /// CAQL's play where D_t is a product set of more than one member (`bap` or
    /// `own-part-of-d`).
    #[serde(default)]
    pub product: crate::abap::bap::Product,
    /// The nearest-play search: `exact`, or `approximate` (the nearest among the newest plays
    /// near the query's most probable state; docs/model.md, "Coordination").
    #[serde(default)]
    pub search: Search,
    /// Steps of more than `history / 2` environments: an even spread of `history / 2` of their
    /// plays enters (`sample`), or the history grows to two steps' plays (`grow`, the rule
    /// before this version; docs/model.md, "ABAP history").
    #[serde(default)]
    pub large_steps: LargeSteps,
}

/// What the ABAP history does with steps of more plays than half its capacity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LargeSteps {
    #[default]
    Sample,
    Grow,
}

/// Which nearest-play search ABAP asks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Search {
    #[default]
    Exact,
    Approximate,
}

/// Environments of one step whose beliefs share a key (every environment just reset shares the
/// initial belief's): do they decide as if at once, each from the history alone, or in turn, in
/// environment order, each seeing the plays of those before it, as one environment's
/// decisions would enter the history one after another (docs/model.md, "Coordination").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SameKey {
    AtOnce,
    #[default]
    InTurn,
}

fn default_alpha_by() -> AlphaBy {
    AlphaBy::Visits
}

fn default_alpha_visits_scale() -> f64 {
    10.0
}

fn default_delta_power() -> f64 {
    0.25
}

fn default_uninformed() -> Uninformed {
    Uninformed::OwnPartOfD
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TeamConfig {
    /// One rule per robot, for training and evaluation; empty: every robot follows
    /// `learn.method` (or `caql eval --method`).
    #[serde(default)]
    pub rules: Vec<Rule>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalConfig {
    pub trials: usize,
    pub horizon: usize,
    /// Trials run side by side.
    pub batch: usize,
    pub seed: u64,
    /// ABAP's history during evaluation: `frozen` (read only, so the trials are independent, as
    /// the protocol says) or `extend` (the evaluation's plays enter it, as ABAP runs online).
    pub history: EvalHistory,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EvalHistory {
    Extend,
    Frozen,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub game: GameConfig,
    pub learn: LearnConfig,
    pub abap: AbapConfig,
    pub eval: EvalConfig,
    #[serde(default)]
    pub team: TeamConfig,
    /// Refuse a model whose parameter table and beliefs would pass this many bytes.
    pub memory_limit_bytes: u64,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            game: GameConfig {
                scenario: "mit".into(),
                robots: 2,
                sensing: SensingKind::Camera,
                p_cell: 0.8,
                p_dir: 0.9,
                gamma: 0.95,
            },
            learn: LearnConfig {
                method: Method::Caql,
                form: Form::SemiGradient,
                transitions: 1_000_000,
                envs: 8,
                seed: 1,
                alpha0: 0.5,
                alpha_scale: 200_000.0,
                alpha_power: 0.6,
                alpha_by: default_alpha_by(),
                alpha_visits_scale: default_alpha_visits_scale(),
                theta0: 5.0,
                init: Init::Relaxed,
                eps0: 0.3,
                eps_scale: 200_000.0,
                tau0: 1.0,
                tau_scale: 200_000.0,
                delta0: 0.2,
                delta_scale: 100_000.0,
                delta_power: default_delta_power(),
                log_every: 10_000,
                checkpoint_every: 200_000,
                episode_limit: 1000,
                initial_row: false,
            },
            abap: AbapConfig {
                m: 12,
                k: 3,
                history: 20_000,
                metric: Metric::L2,
                uninformed: default_uninformed(),
                same_key: SameKey::default(),
                product: Default::default(),
                search: Search::default(),
                large_steps: LargeSteps::default(),
            },
            eval: EvalConfig {
                trials: 2000,
                horizon: 250,
                batch: 250,
                seed: 1_000_003,
                history: EvalHistory::Frozen,
            },
            team: TeamConfig::default(),
            memory_limit_bytes: 8 << 30,
        }
    }
}

/// The largest config file read: a config is a few dozen lines.
const MAX_FILE_BYTES: u64 = 16 << 20;

impl Config {
    /// Reads a config: defaults, then the file's values, then each `key=value` override.
    pub fn load(path: Option<&Path>, overrides: &[String]) -> Result<Config> {
        match path {
            Some(p) => Config::from_text(
                Some(&crate::error::read_text(p, "config", MAX_FILE_BYTES)?),
                &p.display().to_string(),
                overrides,
            ),
            None => Config::from_text(None, "--set", overrides),
        }
    }

    /// As `load`, from a config's text; `origin` names it in errors. An error in a value that
    /// an override set names that `--set`, not the file.
    pub fn from_text(text: Option<&str>, origin: &str, overrides: &[String]) -> Result<Config> {
        let origin = origin.to_string();
        let mut value = toml::Value::try_from(Config::default()).expect("defaults serialise");
        let typed = |value: &toml::Value, origin: &str| -> Result<Config> {
            value.clone().try_into().map_err(|e: toml::de::Error| {
                Error::invalid(origin.to_string(), one_line(&e.to_string()))
            })
        };
        if let Some(text) = text {
            let text = text.strip_prefix('\u{feff}').unwrap_or(text);
            let file: toml::Table = text.parse().map_err(|e: toml::de::Error| {
                Error::invalid(origin.clone(), one_line(&e.to_string()))
            })?;
            merge(&mut value, toml::Value::Table(file), "", &origin)?;
            typed(&value, &origin)?;
        }
        let mut overridden = Vec::new();
        for o in overrides {
            let (key, raw) = o
                .split_once('=')
                .ok_or_else(|| Error::invalid("--set", format!("'{o}' is not key=value")))?;
            let key = key.trim();
            let parsed: toml::Value = format!("v = {raw}")
                .parse::<toml::Table>()
                .map(|mut t| t.remove("v").unwrap())
                .unwrap_or_else(|_| toml::Value::String(raw.to_string()));
            let mut patch = parsed;
            for part in key.split('.').rev() {
                let mut t = toml::Table::new();
                t.insert(part.to_string(), patch);
                patch = toml::Value::Table(t);
            }
            let here = format!("--set {key}");
            merge(&mut value, patch, "", &here)?;
            typed(&value, &here)?;
            overridden.push(key.to_string());
        }
        let cfg = typed(&value, &origin)?;
        if let Err((keys, msg)) = cfg.check_values() {
            // A rule over several keys (as "k <= m/(N+2)") names the last one overridden.
            return Err(
                match overridden.iter().rev().find(|k| keys.contains(&k.as_str())) {
                    Some(k) => Error::invalid(format!("--set {k}"), msg),
                    None => Error::invalid(origin, format!("{}: {msg}", keys[0])),
                },
            );
        }
        Ok(cfg)
    }

    /// Range checks: the first value out of range, as (the keys it involves, the main one
    /// first; what is wrong).
    fn check_values(&self) -> std::result::Result<(), (Vec<&'static str>, String)> {
        let bad = |key: &'static str, msg: String| Err((vec![key], msg));
        if let Some(msg) = crate::scenario::unknown(&self.game.scenario) {
            return bad("game.scenario", msg);
        }
        if self.game.robots == 0 || self.game.robots > crate::model::team::MAX_ROBOTS {
            return bad(
                "game.robots",
                format!(
                    "must be 1..={}, not {}",
                    crate::model::team::MAX_ROBOTS,
                    self.game.robots
                ),
            );
        }
        let l = &self.learn;
        if !(0.0..1.0).contains(&self.game.gamma) {
            return bad(
                "game.gamma",
                format!("must be in [0, 1), not {}", self.game.gamma),
            );
        }
        for (k, v) in [
            ("game.p_cell", self.game.p_cell),
            ("game.p_dir", self.game.p_dir),
        ] {
            if !(v > 0.0 && v <= 1.0) {
                return bad(k, format!("must be in (0, 1], not {v}"));
            }
        }
        if l.envs == 0 {
            return bad("learn.envs", "must be at least 1".into());
        }
        for (k, v) in [
            ("eval.trials", self.eval.trials),
            ("eval.horizon", self.eval.horizon),
            ("eval.batch", self.eval.batch),
        ] {
            if v == 0 {
                return bad(k, "must be at least 1".into());
            }
        }
        // theta and the step sizes live in f32: a value finite in f64 may not be in f32.
        for (k, v) in [
            ("learn.theta0", l.theta0),
            ("learn.alpha0", l.alpha0),
            ("learn.alpha_visits_scale", l.alpha_visits_scale),
        ] {
            if !(v as f32).is_finite() {
                return bad(k, format!("must be finite as a 32-bit float, not {v}"));
            }
        }
        if l.transitions == 0 {
            return bad("learn.transitions", "must be at least 1".into());
        }
        if !(l.alpha_power > 0.5 && l.alpha_power <= 1.0) {
            return bad(
                "learn.alpha_power",
                format!(
                    "must be in (0.5, 1] so that sum alpha = inf and sum alpha^2 < inf, not {}",
                    l.alpha_power
                ),
            );
        }
        for (k, v) in [
            ("learn.alpha0", l.alpha0),
            ("learn.tau0", l.tau0),
            ("learn.alpha_scale", l.alpha_scale),
            ("learn.alpha_visits_scale", l.alpha_visits_scale),
            ("learn.eps_scale", l.eps_scale),
            ("learn.tau_scale", l.tau_scale),
            ("learn.delta_scale", l.delta_scale),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return bad(k, format!("must be a positive number, not {v}"));
            }
        }
        if !(0.0..=1.0).contains(&l.eps0) {
            return bad("learn.eps0", format!("must be in [0, 1], not {}", l.eps0));
        }
        if !(l.delta0 >= 0.0 && l.delta0.is_finite()) {
            return bad(
                "learn.delta0",
                format!("must be a number >= 0, not {}", l.delta0),
            );
        }
        if !(l.delta_power > 0.0 && l.delta_power < 0.5) {
            return bad(
                "learn.delta_power",
                format!(
                    "must be in (0, 0.5) so that sqrt(log log t / t) / delta_t -> 0, not {}",
                    l.delta_power
                ),
            );
        }
        if l.log_every == 0 {
            return bad("learn.log_every", "must be at least 1".into());
        }
        if l.initial_row && l.form == Form::SoftAggregation {
            return Err((
                vec!["learn.initial_row", "learn.form"],
                "needs learn.form = \"semi-gradient\": under soft aggregation the row and theta \
                 would each move to the target, and their sum twice as far"
                    .into(),
            ));
        }
        if self.abap.history == 0 || self.abap.history > MAX_CAPACITY {
            return bad(
                "abap.history",
                format!("must be from 1 to {MAX_CAPACITY} plays"),
            );
        }
        if self.abap.m == 0 {
            return bad("abap.m", "must be at least 1".into());
        }
        let rules = &self.team.rules;
        if !rules.is_empty() && rules.len() != self.game.robots {
            return Err((
                vec!["team.rules", "game.robots"],
                format!(
                    "lists {} rule(s) for {} robots; give one per robot",
                    rules.len(),
                    self.game.robots
                ),
            ));
        }
        if !rules.is_empty() && matches!(l.method, Method::Central | Method::Qmdp) {
            return Err((
                vec!["team.rules", "learn.method"],
                format!(
                    "needs robots that pick their own actions, but learn.method = \"{}\" is one controller",
                    l.method.name()
                ),
            ));
        }
        if let Err(msg) = crate::abap::bap::check_k(self.abap.k, self.abap.m, self.game.robots) {
            return Err((vec!["abap.k", "abap.m", "game.robots"], msg));
        }
        Ok(())
    }

    /// How the team picks its joint actions: `team.rules` if given, else `learn.method`.
    pub fn team(&self) -> Team {
        if self.team.rules.is_empty() {
            Team::All(self.learn.method)
        } else {
            Team::Rules(self.team.rules.clone())
        }
    }

    /// The step size by transitions, `alpha_by = "transitions"`.
    pub fn alpha(&self, t: u64) -> f64 {
        let l = &self.learn;
        l.alpha0 * (1.0 + t as f64 / l.alpha_scale).powf(-l.alpha_power)
    }

    /// The ABAP history's capacity in plays. `abap.history` counts transitions, so the history
    /// spans the same stretch of learning at every E up to half of it, and two steps beyond:
    /// under `LargeSteps::Sample` a step enters at most half of it (`learn::run`'s `Admit`),
    /// under `LargeSteps::Grow` it holds two whole steps' plays.
    pub fn history_capacity(&self) -> usize {
        match self.abap.large_steps {
            LargeSteps::Sample => self.abap.history,
            LargeSteps::Grow => self.abap.history.max(self.learn.envs.saturating_mul(2)),
        }
    }

    /// How the backend sets each update's step size after `t` transitions.
    pub fn step_size(&self, t: u64) -> crate::backend::StepSize {
        let l = &self.learn;
        match l.alpha_by {
            AlphaBy::Transitions => crate::backend::StepSize::Schedule {
                alpha: self.alpha(t) as f32,
            },
            AlphaBy::Visits => crate::backend::StepSize::Visits {
                alpha0: l.alpha0 as f32,
                scale: l.alpha_visits_scale as f32,
                power: l.alpha_power as f32,
            },
        }
    }
    pub fn epsilon(&self, t: u64) -> f64 {
        self.learn.eps0 / (1.0 + t as f64 / self.learn.eps_scale)
    }
    pub fn tau(&self, t: u64) -> f64 {
        self.learn.tau0 / (1.0 + t as f64 / self.learn.tau_scale)
    }
    pub fn delta(&self, t: u64) -> f64 {
        self.learn.delta0 * (1.0 + t as f64 / self.learn.delta_scale).powf(-self.learn.delta_power)
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("config serialises")
    }
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// Merges `patch` into `base`, refusing keys `base` does not have and values of another type.
fn merge(base: &mut toml::Value, patch: toml::Value, path: &str, origin: &str) -> Result<()> {
    match (base, patch) {
        (toml::Value::Table(b), toml::Value::Table(p)) => {
            for (k, v) in p {
                let key = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                let Some(slot) = b.get_mut(&k) else {
                    let known: Vec<&String> = b.keys().collect();
                    return Err(Error::invalid(
                        origin,
                        format!(
                            "unknown key '{key}' (known here: {})",
                            known
                                .iter()
                                .map(|s| s.as_str())
                                .collect::<Vec<_>>()
                                .join(", ")
                        ),
                    ));
                };
                merge(slot, v, &key, origin)?;
            }
            Ok(())
        }
        (b, p) => {
            let same = std::mem::discriminant(b) == std::mem::discriminant(&p)
                || matches!((&*b, &p), (toml::Value::Float(_), toml::Value::Integer(_)));
            if !same {
                return Err(Error::invalid(
                    origin,
                    format!(
                        "key '{path}' must be {}, not {} '{}'",
                        with_article(b.type_str()),
                        p.type_str(),
                        p
                    ),
                ));
            }
            *b = match (&*b, p) {
                (toml::Value::Float(_), toml::Value::Integer(i)) => toml::Value::Float(i as f64),
                (_, p) => p,
            };
            Ok(())
        }
    }
}

/// "an integer", "a string": a TOML type's name as the errors write it.
fn with_article(name: &str) -> String {
    let vowel = name.starts_with(['a', 'e', 'i', 'o', 'u']);
    format!("{} {name}", if vowel { "an" } else { "a" })
}
