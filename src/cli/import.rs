//! `caql import`: a Cassandra navigation `.POMDP` file to a caql map, or checked against one.

use super::*;
use anyhow::{Result, bail};
use caql::checkpoint;
use caql::error::Error;
use caql::model::{import, navigation, pomdp::Pomdp};
use std::path::Path;

pub(crate) fn import_cmd(
    cli: &Session,
    file: &Path,
    output: Option<&Path>,
    verify: bool,
) -> Result<()> {
    let p = Pomdp::read(file)?;
    let mut map = import::import(&p).map_err(|m| Error::invalid(file.display().to_string(), m))?;
    map.name = file
        .file_stem()
        .map_or("imported".into(), |s| s.to_string_lossy().to_uppercase());
    if verify {
        let g = navigation::file_model(&map);
        let (dt, dobs) = navigation::max_difference(&p, &g).expect("same shape by construction");
        if cli.json {
            println!(
                "{}",
                serde_json::json!({"file": file, "cells": map.cells, "max_t_difference": dt, "max_o_difference": dobs})
            );
        } else {
            println!(
                "{}: {} cells, {} links; largest difference T {dt:.3e}, O {dobs:.3e}",
                file.display(),
                map.cells,
                map.links.len()
            );
        }
        if dt > 1e-9 || dobs > 1e-9 {
            bail!(Failed(format!(
                "{}: the regenerated model differs from the file by more than 1e-9",
                file.display()
            )));
        }
    }
    if let Some(out) = output {
        let text = map.to_text(&format!("Imported by `caql import` from {}.\nThe robots are defaults (the file's start to its goal, and back): edit them so that their shortest paths share cells.", file.display()));
        checkpoint::write_atomic(out, text.as_bytes())?;
        if !cli.quiet && !cli.json {
            println!("wrote {} ({} cells)", out.display(), map.cells);
        }
    } else if !verify {
        bail!(Usage(
            "give -o <map> to write the map, or --verify to check the file".into()
        ));
    }
    Ok(())
}
