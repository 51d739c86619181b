//! caql's integration tests: one binary, one module per topic. Tests that read the benchmark `.POMDP` files find
//! them through `CAQL_BENCHMARKS` (set by `.ci/run`); elsewhere they print that they were
//! skipped, unless `CAQL_REQUIRE_BENCHMARKS=1`, which makes a missing folder a failure.

use caql::abap::bap::{self, Decision, JointSpace, Uninformed};
use caql::abap::history::{History, Play, Scratch};
use caql::abap::key::{BeliefKey, Metric};
use caql::backend::cpu::CpuBackend;
use caql::backend::device::Device;
use caql::backend::{Backend, StepSize, UpdateForm};
use caql::belief::exact;
use caql::config::Config;
use caql::model::map::Map;
use caql::model::navigation;
use caql::model::pomdp::Pomdp;
use caql::model::team::{Sensing, TeamGame};
use caql::rng::Stream;
use caql::scenario;
use std::path::{Path, PathBuf};
use std::sync::Arc;

fn benchmarks() -> Option<PathBuf> {
    match std::env::var("CAQL_BENCHMARKS") {
        Ok(d) if Path::new(&d).is_dir() => Some(PathBuf::from(d)),
        _ => {
            if std::env::var("CAQL_REQUIRE_BENCHMARKS").as_deref() == Ok("1") {
                panic!("CAQL_REQUIRE_BENCHMARKS=1 but CAQL_BENCHMARKS does not name a folder");
            }
            eprintln!(
                "skipped: CAQL_BENCHMARKS is not set to the folder of the benchmark .POMDP files"
            );
            None
        }
    }
}

/// Asserts that a run of the binary succeeded, showing its standard error if not.
fn assert_ran(out: &std::process::Output) {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn parse_err(text: &str) -> String {
    Pomdp::parse(text, Path::new("t.POMDP"))
        .unwrap_err()
        .to_string()
}

const HEAD: &str = "discount: 0.9\nvalues: reward\nstates: 2\nactions: 1\nobservations: 2\n";

fn small_map() -> Map {
    // A 2x3 block of cells with one door: small enough for a dense brute-force filter.
    let text = "cells 6\nlink 0 E 1 W open\nlink 1 E 2 W open\nlink 3 E 4 W open\nlink 4 E 5 W door\nlink 0 S 3 N open\nlink 2 S 5 N open\n\
                robot start 0 E goal 2\nrobot start 3 E goal 5\nrobot start 4 N goal 1\n";
    Map::parse(text, Path::new("small")).unwrap()
}

fn game(robots: usize, sensing: Sensing) -> Arc<TeamGame> {
    game_on(small_map(), robots, sensing)
}

fn game_on(map: Map, robots: usize, sensing: Sensing) -> Arc<TeamGame> {
    Arc::new(TeamGame::new(map, robots, sensing, 0.95, 1 << 30).unwrap())
}

/// The paper's protocol on a trained run, on the CPU.
fn judge(
    c: &Config,
    g: &Arc<TeamGame>,
    team: &caql::config::Team,
    t: &caql::learn::train::Trained,
) -> caql::learn::eval::EvalStats {
    caql::learn::eval::evaluate(
        c,
        g,
        team,
        &t.theta,
        &t.history,
        t.transitions,
        &Device::Cpu,
        &mut |_, _| {},
    )
    .unwrap()
}

const CAMERA: Sensing = Sensing::Camera {
    p_cell: 0.8,
    p_dir: 0.9,
};

mod bap_games;
mod belief;
mod cli;
mod config;
mod conformance;
mod fuzz;
mod generator;
mod gpu_kernels;
mod history;
mod learning;
mod maps;
mod mixed;
mod pomdp;
mod resume;
mod shaders;
mod step_size;
mod team;
mod trace;
