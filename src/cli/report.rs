//! `caql report`: Table I over seeds from run folders (their run.json and eval*.json), as
//! mean ± std per scenario and method, with the same-theta columns of the CAQL runs.

use super::Session;
use anyhow::Result;
use caql::config::Method;
use caql::error::Error;
use caql::scenario;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

fn read_json(path: &Path) -> Result<serde_json::Value> {
    let text = caql::error::read_text(path, "run record", caql::runs::MAX_RECORD_BYTES)?;
    Ok(serde_json::from_str(&text)
        .map_err(|e| Error::invalid(path.display().to_string(), format!("not JSON: {e}")))?)
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (n - 1.0).max(1.0);
    (m, var.sqrt())
}

/// One column of the report: a method's own runs, or another rule judged on a method's theta.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
enum Column {
    Own(usize),
    /// (rule, the method that learnt the theta), as indices into `Method::ALL`.
    SameTheta(usize, usize),
}

impl Column {
    fn label(&self) -> String {
        match *self {
            Column::Own(m) => Method::ALL[m].name().to_string(),
            Column::SameTheta(r, m) => format!(
                "{}'s rule on {}'s theta",
                Method::ALL[r].name(),
                Method::ALL[m].name()
            ),
        }
    }
}

fn index_of(method: &str) -> Option<usize> {
    Method::ALL.iter().position(|m| m.name() == method)
}

/// (return, success) of one evaluation file.
fn eval_cell(path: &Path) -> Result<(f64, f64)> {
    let ev = read_json(path)?;
    let get = |k: &str| {
        ev["stats"][k]
            .as_f64()
            .ok_or_else(|| Error::invalid(path.display().to_string(), format!("no stats.{k}")))
    };
    Ok((get("mean_return")?, get("success")?))
}

pub fn report(cli: &Session, runs: &[PathBuf], out: Option<&Path>) -> Result<()> {
    // (map, column) -> seed -> (return, success)
    let mut cells: BTreeMap<(String, Column), BTreeMap<u64, (f64, f64)>> = BTreeMap::new();
    for r in runs {
        caql::runs::finished_run(r)?;
        let meta = read_json(&r.join("run.json"))?;
        let ev_path = r.join("eval.json");
        if !ev_path.exists() {
            return Err(Error::invalid(
                r.display().to_string(),
                "has no eval.json: run `caql eval` on it first",
            )
            .into());
        }
        let method = meta["method"].as_str().and_then(index_of).ok_or_else(|| {
            Error::invalid(r.join("run.json").display().to_string(), "no known method")
        })?;
        let map = meta["map"].as_str().unwrap_or("?").to_string();
        let seed = meta["seed"].as_u64().unwrap_or(0);
        cells
            .entry((map.clone(), Column::Own(method)))
            .or_default()
            .insert(seed, eval_cell(&ev_path)?);
        for (rule, m) in Method::ALL.iter().enumerate() {
            let path = r.join(format!("eval-{}.json", m.name()));
            if rule != method && path.exists() {
                cells
                    .entry((map.clone(), Column::SameTheta(rule, method)))
                    .or_default()
                    .insert(seed, eval_cell(&path)?);
            }
        }
    }
    let mut maps: Vec<String> = cells.keys().map(|k| k.0.clone()).collect();
    maps.dedup();
    // The shipped scenarios in Table I's order, then any other map by name.
    let rank = |map: &String| {
        scenario::all()
            .position(|s| s.label == map)
            .unwrap_or(usize::MAX)
    };
    maps.sort_by_key(|m| (rank(m), m.clone()));
    let mut columns: Vec<Column> = cells.keys().map(|k| k.1.clone()).collect();
    columns.sort();
    columns.dedup();
    // CAQL minus No-Coord per seed: against No-Coord's own run, and against its rule on
    // CAQL's theta (the paper's comparison: "both teams learn the same Q-values").
    let (caql, no_coord) = (index_of("caql").unwrap(), index_of("no-coord").unwrap());
    let gaps = [
        ("caql - no-coord, per seed", Column::Own(no_coord)),
        (
            "caql - no-coord's rule on caql's theta, per seed",
            Column::SameTheta(no_coord, caql),
        ),
    ];
    let gaps: Vec<_> = gaps
        .into_iter()
        .filter(|(_, c)| columns.contains(c) && columns.contains(&Column::Own(caql)))
        .collect();
    let mut md = String::new();
    let labels: Vec<String> = columns
        .iter()
        .map(Column::label)
        .chain(gaps.iter().map(|g| g.0.to_string()))
        .collect();
    let _ = writeln!(md, "| Env. | {} |", labels.join(" | "));
    let _ = writeln!(md, "|---|{}", "---|".repeat(labels.len()));
    let mut rows = Vec::new();
    for map in &maps {
        let mut line = format!("| {map} |");
        let mut row = serde_json::Map::new();
        for c in &columns {
            match cells.get(&(map.clone(), c.clone())) {
                Some(v) => {
                    let (rm, rs) = mean_std(&v.values().map(|x| x.0).collect::<Vec<_>>());
                    let (sm, _) = mean_std(&v.values().map(|x| x.1).collect::<Vec<_>>());
                    let _ = write!(
                        line,
                        " {rm:.3} ± {rs:.3} ({:.2}%, {} seeds) |",
                        100.0 * sm,
                        v.len()
                    );
                    row.insert(c.label(), serde_json::json!({"return_mean": rm, "return_std_over_seeds": rs, "success_mean": sm, "seeds": v.len()}));
                }
                None => line.push_str(" - |"),
            }
        }
        for (label, other) in &gaps {
            let own = cells.get(&(map.clone(), Column::Own(caql)));
            let other = cells.get(&(map.clone(), other.clone()));
            let per_seed: Vec<(u64, f64)> = match (own, other) {
                (Some(a), Some(b)) => a
                    .iter()
                    .filter_map(|(seed, x)| b.get(seed).map(|y| (*seed, x.0 - y.0)))
                    .collect(),
                _ => Vec::new(),
            };
            if per_seed.is_empty() {
                line.push_str(" - |");
            } else {
                let text: Vec<String> = per_seed.iter().map(|(_, g)| format!("{g:+.3}")).collect();
                let _ = write!(line, " {} |", text.join(", "));
            }
            row.insert(
                label.to_string(),
                serde_json::json!(
                    per_seed
                        .iter()
                        .map(|(seed, g)| serde_json::json!({"seed": seed, "gap": g}))
                        .collect::<Vec<_>>()
                ),
            );
        }
        let _ = writeln!(md, "{line}");
        rows.push(serde_json::json!({"map": map, "methods": row}));
    }
    let doc = serde_json::json!({"rows": rows});
    if let Some(o) = out {
        caql::checkpoint::write_atomic(&o.with_extension("md"), md.as_bytes())?;
        caql::checkpoint::write_atomic(
            &o.with_extension("json"),
            serde_json::to_string_pretty(&doc)?.as_bytes(),
        )?;
    }
    if cli.json {
        println!("{}", serde_json::to_string_pretty(&doc)?);
    } else {
        print!("{md}");
    }
    Ok(())
}
