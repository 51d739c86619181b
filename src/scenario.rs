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

/// The six buildings with crossing trips: A and B head-on along one corridor, trips of the
/// paper's length (docs/model.md, "Scenarios and maps"). The default everywhere.
pub const SCENARIOS: [Scenario; 6] = [
    Scenario {
        id: "isr",
        label: "ISR*",
        text: include_str!("../configs/maps/isr.map"),
        config: include_str!("../configs/isr.toml"),
        paper: ((9.916, 100.0), (5.976, 100.00)),
    },
    Scenario {
        id: "mit",
        label: "MIT",
        text: include_str!("../configs/maps/mit.map"),
        config: include_str!("../configs/mit.toml"),
        paper: ((6.963, 100.0), (3.992, 100.00)),
    },
    Scenario {
        id: "pentagon",
        label: "PENTAGON",
        text: include_str!("../configs/maps/pentagon.map"),
        config: include_str!("../configs/pentagon.toml"),
        paper: ((9.275, 100.0), (5.036, 100.00)),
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

/// The earlier start and goal sets, in which B follows A (`<id>-follow`): Table I and the
/// studies in `results/` and docs/experiments.md were measured on these.
pub const FOLLOW: [Scenario; 6] = [
    Scenario {
        id: "isr-follow",
        label: "ISR* follow",
        text: include_str!("../configs/maps/isr-follow.map"),
        config: include_str!("../configs/isr-follow.toml"),
        paper: ((9.916, 100.0), (5.976, 100.00)),
    },
    Scenario {
        id: "mit-follow",
        label: "MIT follow",
        text: include_str!("../configs/maps/mit-follow.map"),
        config: include_str!("../configs/mit-follow.toml"),
        paper: ((6.963, 100.0), (3.992, 100.00)),
    },
    Scenario {
        id: "pentagon-follow",
        label: "PENTAGON follow",
        text: include_str!("../configs/maps/pentagon-follow.map"),
        config: include_str!("../configs/pentagon-follow.toml"),
        paper: ((9.275, 100.0), (5.036, 100.00)),
    },
    Scenario {
        id: "cit-follow",
        label: "CIT follow",
        text: include_str!("../configs/maps/cit-follow.map"),
        config: include_str!("../configs/cit-follow.toml"),
        paper: ((5.900, 100.0), (3.666, 99.90)),
    },
    Scenario {
        id: "suny-follow",
        label: "SUNY follow",
        text: include_str!("../configs/maps/suny-follow.map"),
        config: include_str!("../configs/suny-follow.toml"),
        paper: ((1.800, 100.0), (0.090, 94.85)),
    },
    Scenario {
        id: "cmu-follow",
        label: "CMU* follow",
        text: include_str!("../configs/maps/cmu-follow.map"),
        config: include_str!("../configs/cmu-follow.toml"),
        paper: ((1.628, 100.0), (0.438, 99.10)),
    },
];

/// Every scenario: the crossing sets, then the follow sets.
pub fn all() -> impl Iterator<Item = &'static Scenario> {
    SCENARIOS.iter().chain(FOLLOW.iter())
}

pub fn find(id: &str) -> Option<&'static Scenario> {
    all().find(|s| s.id == id)
}

/// A scenario id or a map file path.
pub fn load_map(name: &str) -> Result<Map> {
    if let Some(s) = find(name) {
        let mut m = Map::parse(s.text, Path::new(&format!("configs/maps/{}.map", s.id)))?;
        m.name = s.label.to_string();
        return Ok(m);
    }
    match unknown(name) {
        Some(msg) => Err(Error::invalid("scenario", msg)),
        // A path: a missing file is reported as one, not as an unknown scenario.
        None => Map::read(Path::new(name)),
    }
}

/// Why `name` is neither a scenario id nor a map file path, if it is neither (a config's
/// check names its key with this, before any map is read).
pub fn unknown(name: &str) -> Option<String> {
    let p = Path::new(name);
    if find(name).is_some()
        || p.exists()
        || name.contains(std::path::MAIN_SEPARATOR)
        || name.ends_with(".map")
    {
        return None;
    }
    let ids: Vec<&str> = all().map(|s| s.id).collect();
    Some(format!(
        "unknown scenario '{name}' (known: {}; or give a map file path)",
        ids.join(" ")
    ))
}
