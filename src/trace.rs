//! Per-step traces of evaluation trials (`caql trace`): the protocol's own trials, recorded
//! through `learn::eval::Watch`, so that trial i of a trace is trial i of `caql eval`. One JSON
//! object per line: a header, then each kept trial's steps and its outcome.

use crate::error::Result;
use crate::learn::eval::{Outcome, STALL_STEPS, Watch};
use crate::learn::run::Envs;
use crate::model::map::DIRS;
use crate::model::navigation::ACTION_NAMES;
use crate::model::team::TeamGame;
use serde::{Deserialize, Serialize};

/// Belief entries kept per step, most likely first.
pub const TOP_ENTRIES: usize = 5;
/// A cell's marginal below this is left out.
pub const MIN_MARGINAL: f64 = 1e-3;
/// The largest trace read whole: 2000 trials of 250 steps come to about a gigabyte; a larger
/// one is better cut with `caql trace --trials`.
const MAX_FILE_BYTES: u64 = 2 << 30;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Line {
    Header(Header),
    Step(Step),
    Trial(Trial),
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub caql_version: String,
    pub scenario: String,
    pub map_name: String,
    /// The map file's text, so that a trace draws without its map.
    pub map_text: String,
    pub robots: usize,
    /// The team's rule (`caql`, `caql+fixed`, ...).
    pub team: String,
    pub horizon: usize,
    pub eval_seed: u64,
    pub gamma: f64,
    pub learnt_transitions: u64,
    pub delta: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub cell: usize,
    pub heading: char,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Entry {
    pub poses: Vec<Pose>,
    pub p: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Choice {
    pub rule: String,
    /// `rule`, `joint`, or ABAP's branch: `sole`, `recent`, `best-response`, `uninformed`,
    /// `few-plays`, `product`.
    pub why: String,
    pub action: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Step {
    pub trial: usize,
    pub t: usize,
    /// The true joint state at the decision.
    pub poses: Vec<Pose>,
    pub belief_top: Vec<Entry>,
    /// Per robot, (cell, probability) of its marginal over cells, most likely first.
    pub marginals: Vec<Vec<(usize, f64)>>,
    pub q: Vec<f32>,
    /// D_t's members, as joint actions.
    pub d: Vec<u32>,
    /// CAQL: the nearest plays ABAP sampled from, (joint action, time).
    pub plays: Vec<(u32, u64)>,
    pub choices: Vec<Choice>,
    pub joint_action: u32,
    pub coordinated: bool,
    /// D_t holds two members whose parts do not combine (`JointSpace::conflict`).
    pub conflict: bool,
    pub reward: f64,
    pub collided: bool,
    pub goal: bool,
    /// Steps the joint state has stayed the same, this one included.
    pub still: usize,
    pub stalled: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Trial {
    pub trial: usize,
    pub success: bool,
    pub discounted_return: f64,
    pub steps: usize,
    /// Failed with the joint state unchanged for the last `STALL_STEPS` steps.
    pub stalled: bool,
}

/// Which trials a trace keeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Keep {
    All,
    Failed,
    Succeeded,
    Stalled,
}

impl Keep {
    fn keeps(self, o: &Outcome) -> bool {
        match self {
            Keep::All => true,
            Keep::Failed => !o.success,
            Keep::Succeeded => o.success,
            Keep::Stalled => o.stalled,
        }
    }
}

/// A trial's decision in flight: the poses, the entries and the beliefs at it.
type Pending = (Vec<Pose>, Vec<Entry>, Vec<Vec<(usize, f64)>>);

/// Records every step of the batch in flight, then keeps the chosen trials' lines.
pub struct Recorder {
    game: std::sync::Arc<TeamGame>,
    rules: Vec<String>,
    keep: Keep,
    from: usize,
    limit: usize,
    /// The batch in flight: each trial's steps, and the poses and beliefs at its decision.
    steps: Vec<Vec<Step>>,
    pending: Vec<Option<Pending>>,
    pub lines: Vec<Line>,
    pub kept: usize,
}

impl Recorder {
    /// Keeps up to `limit` trials from trial `from` on that `keep` selects.
    pub fn new(
        game: std::sync::Arc<TeamGame>,
        rules: Vec<String>,
        header: Header,
        keep: Keep,
        from: usize,
        limit: usize,
    ) -> Recorder {
        Recorder {
            game,
            rules,
            keep,
            from,
            limit,
            steps: Vec::new(),
            pending: Vec::new(),
            lines: vec![Line::Header(header)],
            kept: 0,
        }
    }

    fn poses(&self, x: usize) -> Vec<Pose> {
        let t = self.game.decode(x);
        (0..self.game.robots)
            .map(|i| Pose {
                cell: t[i] / 4,
                heading: DIRS[t[i] % 4],
            })
            .collect()
    }

    /// The belief's top entries and each robot's marginal over cells.
    fn belief_view(&self, belief: &[(usize, f64)]) -> (Vec<Entry>, Vec<Vec<(usize, f64)>>) {
        let mut sorted: Vec<(usize, f64)> = belief.iter().copied().filter(|e| e.1 > 0.0).collect();
        sorted.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        let top = sorted
            .iter()
            .take(TOP_ENTRIES)
            .map(|&(x, p)| Entry {
                poses: self.poses(x),
                p,
            })
            .collect();
        let cells = self.game.map.cells;
        let mut marg = vec![vec![0.0f64; cells]; self.game.robots];
        for &(x, p) in &sorted {
            let t = self.game.decode(x);
            for (i, m) in marg.iter_mut().enumerate() {
                m[t[i] / 4] += p;
            }
        }
        let marginals = marg
            .into_iter()
            .map(|m| {
                let mut v: Vec<(usize, f64)> = m
                    .into_iter()
                    .enumerate()
                    .filter(|e| e.1 >= MIN_MARGINAL)
                    .collect();
                v.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
                v
            })
            .collect();
        (top, marginals)
    }

    fn wanted(&self, trial: usize) -> bool {
        trial >= self.from && self.kept < self.limit
    }
}

impl Watch for Recorder {
    fn before(&mut self, first: usize, k: usize, envs: &mut Envs, done: &[bool]) -> Result<()> {
        envs.record = true;
        if k == 0 {
            self.steps = vec![Vec::new(); done.len()];
        }
        self.pending = vec![None; done.len()];
        for i in 0..done.len() {
            if done[i] || !self.wanted(first + i) {
                continue;
            }
            let belief = envs.backend.belief(i);
            let (top, marginals) = self.belief_view(&belief);
            self.pending[i] = Some((self.poses(envs.states[i]), top, marginals));
        }
        Ok(())
    }

    fn after(
        &mut self,
        first: usize,
        k: usize,
        envs: &Envs,
        rewards: &[f64],
        ran: &[bool],
        still: &[usize],
    ) {
        let space = envs.space;
        for i in 0..ran.len() {
            let Some((poses, belief_top, marginals)) = self.pending[i].take() else {
                continue;
            };
            if !ran[i] {
                continue;
            }
            let u = envs.actions[i];
            let d = envs.d_members(i);
            let choices = (0..self.game.robots)
                .map(|r| Choice {
                    rule: self.rules.get(r).cloned().unwrap_or_default(),
                    why: envs.why.get(i).map_or("rule", |w| w[r].name()).to_string(),
                    action: ACTION_NAMES[space.part(u, r)].to_string(),
                })
                .collect();
            self.steps[i].push(Step {
                trial: first + i,
                t: k,
                poses,
                belief_top,
                marginals,
                q: envs.q_row(i).to_vec(),
                coordinated: d.contains(&u),
                conflict: space.conflict(&d),
                d,
                plays: envs.plays(i).to_vec(),
                choices,
                joint_action: u,
                reward: rewards[i],
                collided: envs.collided[i],
                goal: envs.last_goal[i],
                still: still[i] + 1,
                stalled: still[i] + 1 >= STALL_STEPS,
            });
        }
    }

    fn batch_end(&mut self, first: usize, outcomes: &[Outcome]) -> Result<bool> {
        let steps = std::mem::take(&mut self.steps);
        for (i, (o, s)) in outcomes.iter().zip(steps).enumerate() {
            if !self.wanted(first + i) || !self.keep.keeps(o) {
                continue;
            }
            self.lines.extend(s.into_iter().map(Line::Step));
            self.lines.push(Line::Trial(Trial {
                trial: first + i,
                success: o.success,
                discounted_return: o.discounted_return,
                steps: o.steps,
                stalled: o.stalled,
            }));
            self.kept += 1;
        }
        Ok(self.kept < self.limit)
    }
}

/// Reads a trace file: every line must parse, and the first must be the header.
pub fn read(path: &std::path::Path) -> Result<(Header, Vec<Step>, Vec<Trial>)> {
    let text = crate::error::read_text(path, "trace", MAX_FILE_BYTES)?;
    let name = path.display().to_string();
    let mut header = None;
    let (mut steps, mut trials) = (Vec::new(), Vec::new());
    for (n, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let at = || format!("{name}:{}", n + 1);
        let parsed: Line = serde_json::from_str(line)
            .map_err(|e| crate::error::Error::invalid(at(), format!("not a trace line: {e}")))?;
        match (parsed, &header) {
            (Line::Header(h), None) => header = Some(h),
            (Line::Header(_), Some(_)) => {
                return Err(crate::error::Error::invalid(at(), "a second header"));
            }
            (_, None) => {
                return Err(crate::error::Error::invalid(
                    at(),
                    "the first line must be the header",
                ));
            }
            (Line::Step(s), Some(_)) => steps.push(s),
            (Line::Trial(t), Some(_)) => trials.push(t),
        }
    }
    let header = header.ok_or_else(|| crate::error::Error::invalid(name, "an empty trace"))?;
    Ok((header, steps, trials))
}
