//! `caql simulate`: a random team, step by step.

use super::*;
use anyhow::Result;
use caql::backend::Backend;
use caql::belief::exact;
use caql::model::navigation::ACTION_NAMES;
use caql::model::team::{Sensing, TeamGame};
use caql::rng::Stream;
use caql::scenario;
use std::sync::Arc;

/// The most steps `caql simulate` prints.
pub(crate) const MAX_STEPS: usize = 1_000_000;

pub(crate) fn simulate(
    cli: &Session,
    name: &str,
    steps: usize,
    seed: u64,
    robots: usize,
    sensing: &str,
) -> Result<()> {
    if steps == 0 || steps > MAX_STEPS {
        return Err(
            Error::invalid("--steps", format!("must be 1..={MAX_STEPS}, not {steps}")).into(),
        );
    }
    let max = caql::model::team::MAX_ROBOTS;
    if robots == 0 || robots > max {
        return Err(Error::invalid("--robots", format!("must be 1..={max}, not {robots}")).into());
    }
    let map = scenario::load_map(name)?;
    let sensing = if sensing == "onboard" {
        Sensing::Onboard
    } else {
        Sensing::Camera {
            p_cell: 0.8,
            p_dir: 0.9,
        }
    };
    let game = Arc::new(TeamGame::new(map, robots, sensing, 0.95, 8 << 30)?);
    let mut backend = caql::backend::cpu::CpuBackend::new(game.clone(), 1);
    let mut env = Stream::for_env(seed, 0);
    let mut pick = Stream::for_agent(seed, 0, 0);
    let mut x = game.start_state();
    let (mut total, mut collisions, mut right) = (0.0, 0, 0);
    if !cli.quiet && !cli.json {
        println!(
            "{:>5} {:<28} {:>7} {:>9} {:>8} {:>10}",
            "step", "joint action", "reward", "collided", "entropy", "mode=true"
        );
    }
    for step in 1..=steps {
        let u = pick.below(game.joint_actions);
        let (y, r, collided, goal) = game.step(x, u, &mut env);
        total += r;
        collisions += collided as usize;
        let t = game.decode(y);
        let obs: Vec<u32> = (0..game.robots)
            .map(|i| game.observe_robot(t[i], &mut env) as u32)
            .collect();
        if goal {
            backend.reset(&[0]);
            x = game.start_state();
        } else {
            backend.filter(&[u as u32], &obs, &[false], None);
            x = y;
        }
        let b = backend.belief(0);
        let entropy = exact::entropy(b.iter().map(|e| e.1));
        let mode = b
            .iter()
            .fold((usize::MAX, -1.0), |m, e| if e.1 > m.1 { *e } else { m })
            .0;
        right += (mode == x) as usize;
        if !cli.quiet && !cli.json {
            let names: Vec<&str> = (0..game.robots)
                .map(|i| ACTION_NAMES[game.action_of(u, i)])
                .collect();
            println!(
                "{step:>5} {:<28} {r:>7.1} {:>9} {entropy:>8.3} {:>10}",
                names.join(","),
                collided,
                if mode == x { "yes" } else { "no" }
            );
        }
    }
    if cli.json {
        println!(
            "{}",
            serde_json::json!({"steps": steps, "total_reward": total, "collisions": collisions, "mode_right": right})
        );
    } else if !cli.quiet {
        println!(
            "total reward {total}, collisions {collisions}, most likely joint state right on {right} of {steps} steps"
        );
    }
    Ok(())
}
