//! `caql scenarios`: each shipped scenario's sizes.

use super::*;
use anyhow::Result;
use caql::model::team::{Sensing, TeamGame, belief_bytes};
use caql::scenario;

pub(crate) fn scenarios(cli: &Session) -> Result<()> {
    let mut rows = Vec::new();
    if !cli.json {
        println!(
            "{:<16} {:<16} {:>5} {:>7} {:>12} {:>7} {:>12} {:>12}",
            "id", "name", "cells", "states", "joint states", "actions", "belief", "theta"
        );
    }
    for s in scenario::all() {
        let map = scenario::load_map(s.id)?;
        let game = TeamGame::new(
            map,
            2,
            Sensing::Camera {
                p_cell: 0.8,
                p_dir: 0.9,
            },
            0.95,
            u128::MAX,
        )?;
        let belief = belief_bytes(game.joint_states);
        let theta = (game.joint_states * game.joint_actions * 4) as u128;
        if cli.json {
            rows.push(serde_json::json!({"id": s.id, "label": s.label, "cells": game.map.cells, "robot_states": game.s1, "joint_states": game.valid_joint_states(), "joint_state_indices": game.joint_states, "joint_actions": game.joint_actions, "belief_bytes": belief, "theta_bytes": theta}));
        } else {
            println!(
                "{:<16} {:<16} {:>5} {:>7} {:>12} {:>7} {:>12} {:>12}",
                s.id,
                s.label,
                game.map.cells,
                game.s1,
                game.valid_joint_states(),
                game.joint_actions,
                human(belief),
                human(theta)
            );
        }
    }
    if cli.json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
    } else {
        println!(
            "(2 robots, camera sensing; belief: one environment's dense f32 belief; theta: the parameter table in f32)"
        );
    }
    Ok(())
}

pub(crate) fn human(b: u128) -> String {
    let b = b as f64;
    if b >= 1e9 {
        format!("{:.2} GB", b / 1e9)
    } else if b >= 1e6 {
        format!("{:.2} MB", b / 1e6)
    } else {
        format!("{:.1} kB", b / 1e3)
    }
}
