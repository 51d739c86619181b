//! The six scenarios of the paper, with the maps the project ships (`configs/maps/`), so a
//! plain clone runs without the benchmark files.

use crate::error::{Error, Result};
use crate::model::map::Map;
use std::path::Path;

pub struct Scenario {
    pub id: &'static str,
    /// The name outputs use; stand-ins carry a star.
    pub label: &'static str,
    pub text: &'static str,
    /// `configs/<id>.toml`: the scenario's run configuration.
    pub config: &'static str,
    /// The paper's Table I: (CAQL return, success %), (No-Coord return, success %).
    pub paper: ((f64, f64), (f64, f64)),
}

pub const SCENARIOS: [Scenario; 6] = [
    Scenario {
        id: "isr",
        label: "ISR*",
        text: include_str!("../configs/maps/isr.map"),
        config: include_str!("../configs/isr.toml"),
        paper: ((9.916, 100.0), (5.976, 100.0)),
    },
    Scenario {
        id: "mit",
        label: "MIT",
        text: include_str!("../configs/maps/mit.map"),
        config: include_str!("../configs/mit.toml"),
        paper: ((6.963, 100.0), (3.992, 100.0)),
    },
    Scenario {
        id: "pentagon",
        label: "PENTAGON",
        text: include_str!("../configs/maps/pentagon.map"),
        config: include_str!("../configs/pentagon.toml"),
        paper: ((9.275, 100.0), (5.036, 100.0)),
    },
    Scenario {
        id: "cit",
        label: "CIT",
        text: include_str!("../configs/maps/cit.map"),
        config: include_str!("../configs/cit.toml"),
        paper: ((5.900, 100.0), (3.666, 99.90)),
    },
    Scenario {
        id: "suny",
        label: "SUNY",
        text: include_str!("../configs/maps/suny.map"),
        config: include_str!("../configs/suny.toml"),
        paper: ((1.800, 100.0), (0.090, 94.85)),
    },
    Scenario {
        id: "cmu",
        label: "CMU*",
        text: include_str!("../configs/maps/cmu.map"),
        config: include_str!("../configs/cmu.toml"),
        paper: ((1.628, 100.0), (0.438, 99.10)),
    },
];

pub fn find(id: &str) -> Option<&'static Scenario> {
    SCENARIOS.iter().find(|s| s.id == id)
}

/// A scenario id or a map file path.
pub fn load_map(name: &str) -> Result<Map> {
    if let Some(s) = find(name) {
        let mut m = Map::parse(s.text, Path::new(&format!("configs/maps/{}.map", s.id)))?;
        m.name = s.label.to_string();
        return Ok(m);
    }
    let p = Path::new(name);
    if p.exists() || name.contains(std::path::MAIN_SEPARATOR) || name.ends_with(".map") {
        // A path: a missing file is reported as one, not as an unknown scenario.
        return Map::read(p);
    }
    let ids: Vec<&str> = SCENARIOS.iter().map(|s| s.id).collect();
    Err(Error::invalid(
        "scenario",
        format!(
            "unknown scenario '{name}' (known: {}; or give a map file path)",
            ids.join(" ")
        ),
    ))
}
