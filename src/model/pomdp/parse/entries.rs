//! The `T`, `O` and `R` entries in their single-entry, row and matrix forms.

use super::{Parser, Pick};
use crate::error::Result;
use crate::model::pomdp::lex::Tok;
use crate::model::pomdp::{ROW_TOLERANCE, RewardRule};

/// The table an entry writes: a T row is (action, start state) over the end states, an O row
/// (action, end state) over the observations.
#[derive(Clone, Copy)]
enum Table {
    T,
    O,
}

impl Parser<'_> {
    /// Row (a, s) of `table`.
    fn row_mut(&mut self, table: Table, a: usize, s: usize) -> &mut [f64] {
        let (n, no) = (self.n_states(), self.n_obs());
        let k = a * n + s;
        let (rows, width) = match table {
            Table::T => (&mut self.t, n),
            Table::O => (&mut self.o, no),
        };
        &mut rows[k * width..(k + 1) * width]
    }

    /// Records where row (a, s) of `table` was first written, for its row-sum error.
    fn mark(&mut self, table: Table, a: usize, s: usize, at: (usize, usize)) {
        let k = a * self.n_states() + s;
        let first = match table {
            Table::T => &mut self.t_where[k],
            Table::O => &mut self.o_where[k],
        };
        first.get_or_insert(at);
    }

    /// Sets the rows (a, s), either of which may be every one (`*`), to `row`.
    fn fill_rows(&mut self, table: Table, a: Pick, s: Pick, row: &[f64], at: (usize, usize)) {
        for a in Self::expand(a, self.n_actions()) {
            for s in Self::expand(s, self.n_states()) {
                self.row_mut(table, a, s).copy_from_slice(row);
                self.mark(table, a, s, at);
            }
        }
    }

    /// Sets entry `col` of the rows (a, s), any of them every one (`*`), to `p`.
    fn fill_entries(
        &mut self,
        table: Table,
        a: Pick,
        s: Pick,
        col: Pick,
        p: f64,
        at: (usize, usize),
    ) {
        for a in Self::expand(a, self.n_actions()) {
            for s in Self::expand(s, self.n_states()) {
                let row = self.row_mut(table, a, s);
                let width = row.len();
                row[Self::expand(col, width)].fill(p);
                self.mark(table, a, s, at);
            }
        }
    }

    pub(super) fn trans_entry(&mut self) -> Result<()> {
        let at = self.here();
        let (n, na) = (self.n_states(), self.n_actions());
        let a = self.pick("action", true)?;
        if !matches!(self.peek(), Some(Tok::Colon)) {
            // T: a  followed by a matrix, 'uniform' or 'identity', written in place: a
            // temporary n x n matrix would double the memory of a large model.
            let form = match self.peek() {
                Some(Tok::Word(w @ ("uniform" | "identity"))) => {
                    let w = *w;
                    self.pos += 1;
                    w
                }
                _ => "",
            };
            let m = if form.is_empty() {
                self.prob_list(n * n, "transition matrix")?
            } else {
                Vec::new()
            };
            for a in Self::expand(a, na) {
                for s in 0..n {
                    let row = self.row_mut(Table::T, a, s);
                    match form {
                        "uniform" => row.fill(1.0 / n as f64),
                        "identity" => {
                            row.fill(0.0);
                            row[s] = 1.0;
                        }
                        _ => row.copy_from_slice(&m[s * n..(s + 1) * n]),
                    }
                    self.mark(Table::T, a, s, at);
                }
            }
            return Ok(());
        }
        self.colon()?;
        let s = self.pick("start state", true)?;
        if !matches!(self.peek(), Some(Tok::Colon)) {
            let row: Vec<f64> = match self.peek() {
                Some(Tok::Word("uniform")) => {
                    self.pos += 1;
                    vec![1.0 / n as f64; n]
                }
                Some(Tok::Word("reset")) => {
                    self.pos += 1;
                    match &self.start {
                        Some(b) => b.clone(),
                        None => vec![1.0 / n as f64; n],
                    }
                }
                _ => self.prob_list(n, "transition row")?,
            };
            self.fill_rows(Table::T, a, s, &row, at);
            return Ok(());
        }
        self.colon()?;
        let s2 = self.pick("end state", true)?;
        self.no_colon_before_probability("T")?;
        let p = self.prob("a probability")?;
        self.fill_entries(Table::T, a, s, s2, p, at);
        Ok(())
    }

    fn prob_list(&mut self, n: usize, what: &str) -> Result<Vec<f64>> {
        (0..n)
            .map(|i| {
                let (line, col) = self.here();
                let p = self.number(&format!("{what} entry {} of {n}", i + 1))?;
                if !(0.0..=1.0 + ROW_TOLERANCE).contains(&p) {
                    return Err(self.err_at(
                        line,
                        col,
                        format!("probability {p} is outside [0, 1]"),
                    ));
                }
                Ok(p)
            })
            .collect()
    }

    pub(super) fn obs_entry(&mut self) -> Result<()> {
        let at = self.here();
        let (n, na, no) = (self.n_states(), self.n_actions(), self.n_obs());
        let a = self.pick("action", true)?;
        if !matches!(self.peek(), Some(Tok::Colon)) {
            let uniform = match self.peek() {
                Some(Tok::Word("uniform")) => {
                    self.pos += 1;
                    true
                }
                Some(Tok::Word(w @ ("identity" | "reset"))) => {
                    return Err(self.err(format!("'{w}' is not defined for an observation matrix")));
                }
                _ => false,
            };
            let m = if uniform {
                Vec::new()
            } else {
                self.prob_list(n * no, "observation matrix")?
            };
            for a in Self::expand(a, na) {
                for s2 in 0..n {
                    let row = self.row_mut(Table::O, a, s2);
                    if uniform {
                        row.fill(1.0 / no as f64);
                    } else {
                        row.copy_from_slice(&m[s2 * no..(s2 + 1) * no]);
                    }
                    self.mark(Table::O, a, s2, at);
                }
            }
            return Ok(());
        }
        self.colon()?;
        let s2 = self.pick("end state", true)?;
        if !matches!(self.peek(), Some(Tok::Colon)) {
            let row: Vec<f64> = match self.peek() {
                Some(Tok::Word("uniform")) => {
                    self.pos += 1;
                    vec![1.0 / no as f64; no]
                }
                Some(Tok::Word(w @ ("identity" | "reset"))) => {
                    return Err(self.err(format!("'{w}' is not defined for an observation row")));
                }
                _ => self.prob_list(no, "observation row")?,
            };
            self.fill_rows(Table::O, a, s2, &row, at);
            return Ok(());
        }
        self.colon()?;
        let ob = self.pick("observation", true)?;
        self.no_colon_before_probability("O")?;
        let p = self.prob("a probability")?;
        self.fill_entries(Table::O, a, s2, ob, p, at);
        Ok(())
    }

    pub(super) fn reward_entry(&mut self) -> Result<()> {
        let (n, no) = (self.n_states(), self.n_obs());
        let action = self.pick("action", true)?;
        self.colon()?;
        let start = self.pick("start state", true)?;
        if !matches!(self.peek(), Some(Tok::Colon)) {
            // R: a : s  followed by an (end state x observation) matrix.
            let m = self.numbers(n * no, "reward matrix")?;
            for s2 in 0..n {
                for o in 0..no {
                    self.rewards.push(RewardRule {
                        action,
                        start,
                        end: Some(s2),
                        obs: Some(o),
                        value: m[s2 * no + o],
                    });
                }
            }
            return Ok(());
        }
        self.colon()?;
        let end = self.pick("end state", true)?;
        if !matches!(self.peek(), Some(Tok::Colon)) {
            let row = self.numbers(no, "reward row")?;
            for (o, &value) in row.iter().enumerate() {
                self.rewards.push(RewardRule {
                    action,
                    start,
                    end,
                    obs: Some(o),
                    value,
                });
            }
            return Ok(());
        }
        self.colon()?;
        let obs = self.pick("observation", true)?;
        let value = self.number("a reward")?;
        self.rewards.push(RewardRule {
            action,
            start,
            end,
            obs,
            value,
        });
        Ok(())
    }
}
