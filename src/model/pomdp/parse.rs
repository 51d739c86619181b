//! The parser: header lines, name lists and the start belief, the tables' allocation once
//! their sizes are known, and the final check that every row sums to 1. The `T`/`O`/`R`
//! entries are in `entries`.

mod entries;

use super::lex::{KEYWORDS, Tok, Token, as_number, tokenize};
use super::{MAX_TABLE_BYTES, Pomdp, ROW_TOLERANCE, RewardRule, Values};
use crate::error::{Error, Result, Span};
use std::path::{Path, PathBuf};

/// A declared list: a count (names are the indices) or the names, so that a count costs nothing
/// until the tables' size has been checked.
#[derive(Debug, Clone)]
enum Names {
    Count(usize),
    List(Vec<String>),
}

impl Names {
    fn len(&self) -> usize {
        match self {
            Names::Count(n) => *n,
            Names::List(v) => v.len(),
        }
    }
    fn position(&self, w: &str) -> Option<usize> {
        match self {
            Names::Count(_) => None,
            Names::List(v) => v.iter().position(|n| n == w),
        }
    }
    fn name(&self, i: usize) -> String {
        match self {
            Names::Count(_) => i.to_string(),
            Names::List(v) => v[i].clone(),
        }
    }
    fn into_vec(self) -> Vec<String> {
        match self {
            Names::Count(n) => (0..n).map(|i| i.to_string()).collect(),
            Names::List(v) => v,
        }
    }
}

/// A reference to a state, action or observation: an index or `*`.
type Pick = Option<usize>;

pub(super) struct Parser<'a> {
    toks: Vec<Token<'a>>,
    pos: usize,
    file: PathBuf,
    end_line: usize,
    discount: Option<f64>,
    values: Values,
    states: Option<Names>,
    actions: Option<Names>,
    obs: Option<Names>,
    start: Option<Vec<f64>>,
    t: Vec<f64>,
    o: Vec<f64>,
    rewards: Vec<RewardRule>,
    /// Position of the first `T`/`O` entry of each row, for row-sum errors.
    t_where: Vec<Option<(usize, usize)>>,
    o_where: Vec<Option<(usize, usize)>>,
}

impl<'a> Parser<'a> {
    pub(super) fn new(text: &'a str, file: &Path) -> Self {
        Parser {
            toks: tokenize(text),
            pos: 0,
            file: file.to_path_buf(),
            end_line: text.lines().count().max(1),
            discount: None,
            values: Values::Reward,
            states: None,
            actions: None,
            obs: None,
            start: None,
            t: Vec::new(),
            o: Vec::new(),
            rewards: Vec::new(),
            t_where: Vec::new(),
            o_where: Vec::new(),
        }
    }

    fn err_at(&self, line: usize, col: usize, msg: impl Into<String>) -> Error {
        Error::Parse {
            span: Span {
                file: self.file.clone(),
                line,
                col,
            },
            msg: msg.into(),
        }
    }

    /// An error at the current token (or at the end of the file).
    fn err(&self, msg: impl Into<String>) -> Error {
        match self.toks.get(self.pos) {
            Some(t) => self.err_at(t.line, t.col, msg),
            None => self.err_at(self.end_line, 1, format!("{} (end of file)", msg.into())),
        }
    }

    fn peek(&self) -> Option<&Tok<'a>> {
        self.toks.get(self.pos).map(|t| &t.tok)
    }

    fn here(&self) -> (usize, usize) {
        self.toks
            .get(self.pos)
            .map_or((self.end_line, 1), |t| (t.line, t.col))
    }

    fn word(&mut self, what: &str) -> Result<&'a str> {
        match self.peek() {
            Some(Tok::Word(w)) => {
                let w = *w;
                self.pos += 1;
                Ok(w)
            }
            Some(Tok::Colon) => Err(self.err(format!("expected {what}, found ':'"))),
            None => Err(self.err(format!("expected {what}"))),
        }
    }

    fn colon(&mut self) -> Result<()> {
        match self.peek() {
            Some(Tok::Colon) => {
                self.pos += 1;
                Ok(())
            }
            Some(Tok::Word(w)) => Err(self.err(format!("expected ':', found '{w}'"))),
            None => Err(self.err("expected ':'")),
        }
    }

    fn number(&mut self, what: &str) -> Result<f64> {
        match self.peek() {
            Some(Tok::Word(w)) => match as_number(w) {
                Some(v) => {
                    self.pos += 1;
                    Ok(v)
                }
                None => Err(self.err(format!("expected {what} (a number), found '{w}'"))),
            },
            Some(Tok::Colon) => Err(self.err(format!("expected {what} (a number), found ':'"))),
            None => Err(self.err(format!("expected {what} (a number)"))),
        }
    }

    fn next_is_number(&self) -> bool {
        matches!(self.peek(), Some(Tok::Word(w)) if as_number(w).is_some())
    }

    pub(super) fn run(mut self) -> Result<Pomdp> {
        while let Some(tok) = self.peek() {
            let (line, col) = self.here();
            let key = match tok {
                Tok::Word(w) if KEYWORDS.contains(w) => *w,
                Tok::Word(w) => {
                    return Err(self.err(format!(
                        "unexpected '{w}': expected one of {}",
                        KEYWORDS.join(", ")
                    )));
                }
                Tok::Colon => return Err(self.err("unexpected ':'")),
            };
            self.pos += 1;
            match key {
                "discount" => {
                    self.colon()?;
                    let d = self.number("the discount")?;
                    if !(0.0..=1.0).contains(&d) {
                        return Err(self.err_at(
                            line,
                            col,
                            format!("discount {d} is outside [0, 1]"),
                        ));
                    }
                    self.discount = Some(d);
                }
                "values" => {
                    self.colon()?;
                    self.values = match self.word("'reward' or 'cost'")? {
                        "reward" => Values::Reward,
                        "cost" => Values::Cost,
                        w => {
                            return Err(self.err_at(
                                line,
                                col,
                                format!("values must be 'reward' or 'cost', not '{w}'"),
                            ));
                        }
                    };
                }
                "states" | "actions" | "observations" => {
                    self.colon()?;
                    let names = self.name_list(key)?;
                    let slot = match key {
                        "states" => &mut self.states,
                        "actions" => &mut self.actions,
                        _ => &mut self.obs,
                    };
                    if slot.is_some() {
                        return Err(self.err_at(line, col, format!("'{key}' given twice")));
                    }
                    *slot = Some(names);
                    self.allocate_if_ready(line, col)?;
                }
                "start" => self.start_entry(line, col)?,
                "T" => {
                    self.need_tables(line, col, "T")?;
                    self.colon()?;
                    self.trans_entry()?;
                }
                "O" => {
                    self.need_tables(line, col, "O")?;
                    self.colon()?;
                    self.obs_entry()?;
                }
                _ => {
                    self.need_tables(line, col, "R")?;
                    self.colon()?;
                    self.reward_entry()?;
                }
            }
        }
        self.finish()
    }

    fn name_list(&mut self, key: &str) -> Result<Names> {
        if self.next_is_number() {
            let (line, col) = self.here();
            let v = self.number("a count")?;
            if v.fract() != 0.0 || !(1.0..=1e7).contains(&v) {
                return Err(self.err_at(
                    line,
                    col,
                    format!("the number of {key} must be a whole number from 1, not {v}"),
                ));
            }
            return Ok(Names::Count(v as usize));
        }
        let mut names: Vec<String> = Vec::new();
        let first_line = self.here().0;
        while let Some(Tok::Word(w)) = self.peek() {
            // A keyword ends the list where a section begins: followed by ':', or first on a
            // later line (as in `start include: ...`).
            if KEYWORDS.contains(w)
                && (matches!(
                    self.toks.get(self.pos + 1).map(|t| &t.tok),
                    Some(Tok::Colon)
                ) || (self.here().0 > first_line && self.line_starts_here()))
            {
                break;
            }
            if names.iter().any(|n| n == w) {
                return Err(self.err(format!("{key} name '{w}' given twice")));
            }
            names.push(w.to_string());
            self.pos += 1;
        }
        if names.is_empty() {
            return Err(self.err(format!("expected a count or a list of {key}")));
        }
        Ok(Names::List(names))
    }

    /// Some writers put a ':' before the probability of a `T:` or `O:` entry; Cassandra's
    /// grammar has none there, and the message says so.
    fn no_colon_before_probability(&self, what: &str) -> Result<()> {
        if matches!(self.peek(), Some(Tok::Colon)) {
            return Err(self.err(format!(
                "non-standard '{what}:' entry: a ':' before the probability is not in Cassandra's grammar (write '{what}: a : x : y p')"
            )));
        }
        Ok(())
    }

    /// Whether the token at `pos` is the first of its line.
    fn line_starts_here(&self) -> bool {
        self.pos == 0
            || self
                .toks
                .get(self.pos - 1)
                .is_some_and(|t| t.line != self.toks[self.pos].line)
    }

    fn allocate_if_ready(&mut self, line: usize, col: usize) -> Result<()> {
        let (Some(s), Some(a), Some(o)) = (&self.states, &self.actions, &self.obs) else {
            return Ok(());
        };
        let (s, a, o) = (s.len() as u128, a.len() as u128, o.len() as u128);
        let need = (a * s * s + a * s * o) * 8;
        if need > MAX_TABLE_BYTES {
            return Err(self.err_at(line, col, format!("tables of {s} states, {a} actions, {o} observations need {need} bytes, over the reader's limit of {MAX_TABLE_BYTES}")));
        }
        let (s, a, o) = (s as usize, a as usize, o as usize);
        self.t = vec![0.0; a * s * s];
        self.o = vec![0.0; a * s * o];
        self.t_where = vec![None; a * s];
        self.o_where = vec![None; a * s];
        Ok(())
    }

    fn need_tables(&self, line: usize, col: usize, what: &str) -> Result<()> {
        if self.t.is_empty() {
            return Err(self.err_at(
                line,
                col,
                format!(
                    "'{what}' entry before 'states', 'actions' and 'observations' are all declared"
                ),
            ));
        }
        Ok(())
    }

    fn n_states(&self) -> usize {
        self.states.as_ref().map_or(0, |v| v.len())
    }
    fn n_actions(&self) -> usize {
        self.actions.as_ref().map_or(0, |v| v.len())
    }
    fn n_obs(&self) -> usize {
        self.obs.as_ref().map_or(0, |v| v.len())
    }

    /// Resolves a name or an index in `names` (`*` allowed when `wild`).
    fn pick(&mut self, kind: &str, wild: bool) -> Result<Pick> {
        let (line, col) = self.here();
        let w = self.word(kind)?;
        if w == "*" {
            return if wild {
                Ok(None)
            } else {
                Err(self.err_at(line, col, format!("'*' is not allowed for the {kind} here")))
            };
        }
        let names = match kind {
            "state" | "start state" | "end state" => self.states.as_ref(),
            "action" => self.actions.as_ref(),
            _ => self.obs.as_ref(),
        };
        let names = names.ok_or_else(|| {
            self.err_at(
                line,
                col,
                format!("{kind} used before its list is declared"),
            )
        })?;
        if let Some(i) = names.position(w) {
            return Ok(Some(i));
        }
        if let Ok(i) = w.parse::<usize>() {
            if i < names.len() {
                return Ok(Some(i));
            }
            return Err(self.err_at(
                line,
                col,
                format!("{kind} {i} is out of range (there are {})", names.len()),
            ));
        }
        Err(self.err_at(line, col, format!("unknown {kind} '{w}'")))
    }

    fn numbers(&mut self, n: usize, what: &str) -> Result<Vec<f64>> {
        (0..n)
            .map(|i| self.number(&format!("{what} entry {} of {n}", i + 1)))
            .collect()
    }

    fn start_entry(&mut self, line: usize, col: usize) -> Result<()> {
        let s = self.n_states();
        if s == 0 {
            return Err(self.err_at(line, col, "'start' before 'states'"));
        }
        let mut b = vec![0.0; s];
        match self.peek() {
            Some(Tok::Word(w @ ("include" | "exclude"))) => {
                let include = *w == "include";
                self.pos += 1;
                self.colon()?;
                let mut listed = vec![false; s];
                let mut any = false;
                while let Some(Tok::Word(w)) = self.peek() {
                    if KEYWORDS.contains(w)
                        && matches!(
                            self.toks.get(self.pos + 1).map(|t| &t.tok),
                            Some(Tok::Colon)
                        )
                    {
                        break;
                    }
                    let i = self.pick("state", false)?.expect("no wildcard");
                    listed[i] = true;
                    any = true;
                }
                if !any {
                    return Err(self.err("expected a list of states"));
                }
                let chosen: Vec<usize> = (0..s).filter(|&i| listed[i] == include).collect();
                if chosen.is_empty() {
                    return Err(self.err_at(line, col, "'start exclude' leaves no state"));
                }
                for &i in &chosen {
                    b[i] = 1.0 / chosen.len() as f64;
                }
            }
            _ => {
                self.colon()?;
                match self.peek() {
                    Some(Tok::Word("uniform")) => {
                        self.pos += 1;
                        b.fill(1.0 / s as f64);
                    }
                    _ if self.next_is_number() => {
                        let mut count = 0;
                        while self.toks.get(self.pos + count).is_some_and(
                            |t| matches!(t.tok, Tok::Word(w) if as_number(w).is_some()),
                        ) {
                            count += 1;
                        }
                        if count == s {
                            b = self.numbers(s, "start")?;
                        } else if count == 1 {
                            let i = self.pick("state", false)?.expect("no wildcard");
                            b[i] = 1.0;
                        } else {
                            return Err(
                                self.err(format!("start vector has {count} entries, expected {s}"))
                            );
                        }
                    }
                    _ => {
                        let i = self.pick("state", false)?.expect("no wildcard");
                        b[i] = 1.0;
                    }
                }
            }
        }
        if b.iter().any(|&p| p < 0.0) || (b.iter().sum::<f64>() - 1.0).abs() > ROW_TOLERANCE {
            return Err(self.err_at(
                line,
                col,
                format!(
                    "start distribution sums to {}, not 1",
                    b.iter().sum::<f64>()
                ),
            ));
        }
        self.start = Some(b);
        Ok(())
    }

    fn expand(p: Pick, n: usize) -> std::ops::Range<usize> {
        match p {
            Some(i) => i..i + 1,
            None => 0..n,
        }
    }

    fn prob(&mut self, what: &str) -> Result<f64> {
        let (line, col) = self.here();
        let p = self.number(what)?;
        if !(0.0..=1.0 + ROW_TOLERANCE).contains(&p) {
            return Err(self.err_at(line, col, format!("probability {p} is outside [0, 1]")));
        }
        Ok(p)
    }

    fn finish(self) -> Result<Pomdp> {
        let eof = |what: &str| self.err_at(self.end_line, 1, format!("missing '{what}:' line"));
        let states = self.states.clone().ok_or_else(|| eof("states"))?;
        let actions = self.actions.clone().ok_or_else(|| eof("actions"))?;
        let obs = self.obs.clone().ok_or_else(|| eof("observations"))?;
        let (n, na, no) = (states.len(), actions.len(), obs.len());
        let check = |table: &[f64],
                     width: usize,
                     k: usize,
                     at: Option<(usize, usize)>,
                     what: &str|
         -> Result<()> {
            let sum: f64 = table[k * width..(k + 1) * width].iter().sum();
            if (sum - 1.0).abs() > ROW_TOLERANCE {
                let (line, col) = at.unwrap_or((self.end_line, 1));
                return Err(self.err_at(
                    line,
                    col,
                    format!(
                        "{what} row (action {}, {} {}) sums to {sum}, not 1",
                        actions.name(k / n),
                        if what == "T" { "state" } else { "end state" },
                        states.name(k % n)
                    ),
                ));
            }
            Ok(())
        };
        for k in 0..na * n {
            check(&self.t, n, k, self.t_where[k], "T")?;
            check(&self.o, no, k, self.o_where[k], "O")?;
        }
        Ok(Pomdp {
            discount: self.discount.unwrap_or(1.0),
            values: self.values,
            start: self
                .start
                .clone()
                .unwrap_or_else(|| vec![1.0 / n as f64; n]),
            state_names: states.into_vec(),
            action_names: actions.into_vec(),
            obs_names: obs.into_vec(),
            t: self.t,
            o: self.o,
            rewards: self.rewards,
        })
    }
}
