//! `caql bench --history RUN`: the nearest-play search alone, over a run's saved history, with
//! the newest plays as the queries, asked of the history as it stood before they entered it
//! (they are the last step's beliefs, so they ask what training asked). The figure to watch
//! when changing the search: it leaves the filter, the rules and the machine's other work out.

use super::eval::load_run;
use anyhow::Result;
use caql::abap::history::{History, Near, Scratch, SearchCounts};
use caql::abap::key::{BeliefKey, KeyBits};
use caql::error::Error;
use rayon::prelude::*;
use serde_json::{Value, json};
use std::collections::HashSet;
use std::path::Path;
use std::time::Instant;

/// Searches over `run`'s history for the newest `e` plays' distinct keys, repeated for about
/// `seconds`, on one thread and on all of them.
pub fn search_rates(run: &Path, envs: &[usize], seconds: f64) -> Result<Vec<Value>> {
    let loaded = load_run(run, &[], None)?;
    let (history, m) = (&loaded.history, loaded.cfg.abap.m);
    if history.is_empty() {
        return Err(Error::invalid(
            run.display().to_string(),
            "its history is empty (a run of a method without ABAP?)",
        )
        .into());
    }
    let plays: Vec<_> = history.in_order().copied().collect();
    let mut rows = Vec::new();
    for &e in envs {
        // The history as it stood before its newest `e` plays were pushed: those were asked then.
        let cut = plays.len().saturating_sub(e);
        let mut before = History::new(history.capacity(), history.metric());
        plays[..cut].iter().for_each(|p| before.push(*p));
        let history = &before;
        let mut seen = HashSet::new();
        let arrived: Vec<_> = plays[cut..]
            .iter()
            .map(|p| p.key)
            .filter(|k| seen.insert(KeyBits::of(k)))
            .collect();
        // Searched in training's order; in the order they arrived, only to show what it gains.
        let mut queries = arrived.clone();
        queries.sort_by_cached_key(|k| k.search_place());
        let one_thread = |queries: &[BeliefKey]| {
            timed(seconds, || {
                let mut w = Scratch::default();
                queries
                    .iter()
                    .map(|q| history.nearest_in(q, m, &mut w).len())
                    .sum()
            })
        };
        let one_arrived = one_thread(&arrived);
        let one = one_thread(&queries);
        // Each query asked twice in a row: the second finds its lists and keys in the cache,
        // so its time is the search's work without the waits on memory.
        let twice = timed(seconds, || {
            let mut w = Scratch::default();
            queries
                .iter()
                .map(|q| {
                    history.nearest_in(q, m, &mut w).len() + history.nearest_in(q, m, &mut w).len()
                })
                .sum()
        });
        let mut w = Scratch::default();
        queries.iter().for_each(|q| {
            history.nearest_in(q, m, &mut w);
        });
        let all = timed(seconds, || {
            queries
                .par_iter()
                .map_init(Scratch::default, |w, q| history.nearest_in(q, m, w).len())
                .sum()
        });
        // The approximate search (`abap.search = "approximate"`): its time, and how often it
        // gives the exact answer, or at least the joint actions BAP reads from it.
        let approx = timed(seconds, || {
            let mut w = Scratch::default();
            queries
                .iter()
                .map(|q| history.nearest_approx_in(q, m, &mut w).len())
                .sum()
        });
        let agreement = agreement(history, &queries, m);
        // The newest plays entering the history as training pushes them: into a full history
        // that evicts its oldest play for each, with keys it has not held, the norm order
        // merged at the end (serial in training, beside the filter). The saved history holds
        // at most its capacity, so the one before them is full at `cut` plays. Each round
        // builds it anew, off the clock and by pushes, so that its lists have grown as in
        // training. (Pushing the same plays again instead finds each key's twin, whose check in
        // the norm order cost ten times what it costs in training.)
        let newest = &plays[cut..];
        let full = || {
            let mut h = History::new(cut, history.metric());
            plays[..cut].iter().for_each(|p| h.push(*p));
            h.settle();
            h
        };
        let (start, mut spent, mut pushed) = (Instant::now(), 0.0, 0usize);
        while pushed == 0 || start.elapsed().as_secs_f64() < seconds {
            let mut h = full();
            let clock = Instant::now();
            newest.iter().for_each(|p| h.push(*p));
            h.settle();
            spent += clock.elapsed().as_secs_f64();
            pushed += newest.len();
            std::hint::black_box(h.len());
        }
        rows.push(json!({
            "inserts_per_s": pushed as f64 / spent.max(1e-12),
            "plays": history.len(),
            "capacity": history.capacity(),
            "m": m,
            "newest": e,
            "queries": queries.len(),
            "queries_per_s_one_thread": queries.len() as f64 / one,
            "queries_per_s_all_threads": queries.len() as f64 / all,
            "us_per_query_one_thread": 1e6 * one / queries.len() as f64,
            "us_per_query_one_thread_in_arrival_order": 1e6 * one_arrived / queries.len() as f64,
            "us_per_query_asked_again": 1e6 * (twice - one).max(0.0) / queries.len() as f64,
            "per_query": per_query(&w.counts),
            "approximate": {
                "us_per_query_one_thread": 1e6 * approx / queries.len() as f64,
                "answers_equal": agreement.0,
                "joint_actions_equal": agreement.1,
                "plays_shared": agreement.2,
            },
            "threads": rayon::current_num_threads(),
        }));
    }
    Ok(rows)
}

/// Over `queries`, against the exact search: the share of approximate answers that hold the
/// exact one's plays in its order; the share that hold the same joint actions as many times
/// each (all that BAP reads); the mean share of the exact answer's plays they hold.
fn agreement(history: &History, queries: &[BeliefKey], m: usize) -> (f64, f64, f64) {
    let slots = |a: &[Near]| a.iter().map(|n| n.slot).collect::<Vec<_>>();
    let joint = |a: &[Near]| {
        let mut v: Vec<u32> = a.iter().map(|n| n.action).collect();
        v.sort_unstable();
        v
    };
    let (mut equal, mut actions, mut shared) = (0usize, 0usize, 0.0f64);
    let mut w = Scratch::default();
    for q in queries {
        let exact = history.nearest_in(q, m, &mut w);
        let approx = history.nearest_approx_in(q, m, &mut w);
        equal += (slots(&exact) == slots(&approx)) as usize;
        actions += (joint(&exact) == joint(&approx)) as usize;
        let kept = exact
            .iter()
            .filter(|e| approx.iter().any(|a| a.slot == e.slot))
            .count();
        shared += kept as f64 / exact.len().max(1) as f64;
    }
    let n = queries.len().max(1) as f64;
    (equal as f64 / n, actions as f64 / n, shared / n)
}

/// The searches' counts as means per query.
fn per_query(c: &SearchCounts) -> Value {
    let q = c.queries.max(1) as f64;
    let mean = |x: u64| x as f64 / q;
    json!({
        "lists_walked": mean(c.lists),
        "postings_walked": mean(c.postings),
        "plays_met": mean(c.met),
        "walked_every_list": mean(c.walked_all),
        "stopped_for_light_plays": mean(c.light_stops),
        "loose_bounds_measured": mean(c.loose),
        "light_plays_measured": mean(c.light),
        "upper_bounds": mean(c.bounds),
        "final_candidates": mean(c.candidates),
        "final_distances": mean(c.distances),
    })
}

/// Seconds per call of `f`, over at least one call and about `seconds` in all.
fn timed(seconds: f64, mut f: impl FnMut() -> usize) -> f64 {
    let start = Instant::now();
    let mut calls = 0u32;
    while calls == 0 || start.elapsed().as_secs_f64() < seconds {
        std::hint::black_box(f());
        calls += 1;
    }
    start.elapsed().as_secs_f64() / calls as f64
}

/// One row as a line.
pub fn describe(row: &Value) -> String {
    let q = |k: &str| row["per_query"][k].as_f64().unwrap_or(0.0);
    let m = row["m"].as_f64().unwrap_or(0.0);
    let a = |k: &str| row["approximate"][k].as_f64().unwrap_or(0.0);
    format!(
        "search over {} plays (m = {}), the {} after them as queries ({} distinct): {:.0} queries/s on one thread ({:.2} us a query, {:.2} asked again at once, {:.2} in the order they arrived), {:.0} on {}; {:.0} plays/s entering the history; per query {:.1} postings walked, {:.1} plays met, {:.1} keys read in full; approximate search {:.2} us a query, its answer the exact one for {:.1}% of queries, the same joint actions for {:.1}%, {:.1}% of the exact plays",
        row["plays"],
        row["m"],
        row["newest"],
        row["queries"],
        row["queries_per_s_one_thread"].as_f64().unwrap_or(0.0),
        row["us_per_query_one_thread"].as_f64().unwrap_or(0.0),
        row["us_per_query_asked_again"].as_f64().unwrap_or(0.0),
        row["us_per_query_one_thread_in_arrival_order"]
            .as_f64()
            .unwrap_or(0.0),
        row["queries_per_s_all_threads"].as_f64().unwrap_or(0.0),
        row["threads"],
        row["inserts_per_s"].as_f64().unwrap_or(0.0),
        q("postings_walked"),
        q("plays_met"),
        q("loose_bounds_measured")
            + q("light_plays_measured")
            + q("final_distances")
            + m * q("upper_bounds"),
        a("us_per_query_one_thread"),
        100.0 * a("answers_equal"),
        100.0 * a("joint_actions_equal"),
        100.0 * a("plays_shared"),
    )
}
