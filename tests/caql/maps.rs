use super::*;

fn err(text: &str) -> String {
    Map::parse(text, Path::new("m.map"))
        .unwrap_err()
        .to_string()
}

#[test]
fn no_scenario_parks_a_robot_in_the_other_ones_way() {
    // The leader (A) resting on its goal cell must not lie on the follower's path, nor within
    // reach (two cells ahead) of any of its forward moves: the collision rule would then
    // block the follower for good, and only A leaving its goal again could free it.
    for s in scenario::all() {
        let m = scenario::load_map(s.id).unwrap();
        let (home, mover) = (0, 1);
        let parked = m.robots[home].goal;
        let path = m
            .shortest_path(m.robots[mover].start, m.robots[mover].goal)
            .unwrap();
        for w in path.windows(2) {
            let d = (0..4).find(|&d| m.next(w[0], d) == Some(w[1])).unwrap();
            assert!(
                w[1] != parked && m.next(w[1], d) != Some(parked),
                "{}: robot {mover}'s move {} -> {} can reach robot {home}'s goal {parked}",
                s.id,
                w[0],
                w[1]
            );
        }
    }
}

#[test]
fn every_scenario_has_sharing_paths() {
    for s in scenario::all() {
        let m = scenario::load_map(s.id).unwrap();
        let a = m
            .shortest_path(m.robots[0].start, m.robots[0].goal)
            .unwrap();
        let b = m
            .shortest_path(m.robots[1].start, m.robots[1].goal)
            .unwrap();
        assert!(
            a.iter().any(|c| b.contains(c)),
            "{}: paths must share cells",
            s.id
        );
    }
}

#[test]
fn bad_maps_name_the_line() {
    let ok = "cells 3\nlink 0 E 1 W open\nlink 1 E 2 W door\n";
    assert!(Map::parse(&format!("{ok}robot start 0 E goal 2\n"), Path::new("m")).is_ok());
    let e = err(&format!("{ok}robot start 0 E goal 0\n"));
    assert!(e.starts_with("m.map:4:") && e.contains("same cell"), "{e}");
    let e = err(&format!("{ok}robot start 0 E goal 9\n"));
    assert!(e.starts_with("m.map:4:") && e.contains("outside"), "{e}");
    let e = err(&format!(
        "{ok}robot start 0 E goal 2\nrobot start 0 N goal 1\n"
    ));
    assert!(e.starts_with("m.map:5:") && e.contains("same cell"), "{e}");
    let e = err("cells 3\nlink 0 E 1 W open\nrobot start 0 E goal 2\n");
    assert!(e.contains("cannot reach"), "{e}");
    let e = err("cells 3\nlink 0 E 1 W opn\n");
    assert!(
        e.starts_with("m.map:2:") && e.contains("open or door"),
        "{e}"
    );
    let e = err("cells 3\nlink 0 E 1\n");
    assert!(e.starts_with("m.map:2:"), "{e}");
    let e = err("cells 2\nlink 0 E 1 W open\nlink 0 E 1 N open\n");
    assert!(e.starts_with("m.map:3:") && e.contains("already"), "{e}");
    let e = err("cells 2\nlink 0 Q 1 W open\n");
    assert!(e.contains("heading"), "{e}");
    let e = err("link 0 E 1 W open\n");
    assert!(e.contains("missing 'cells'"), "{e}");
}

#[test]
fn a_joint_space_beyond_memory_is_refused_before_allocation() {
    let m = scenario::load_map("cmu").unwrap();
    let e = TeamGame::new(m, 3, Sensing::Onboard, 0.95, 8 << 30)
        .unwrap_err()
        .to_string();
    assert!(e.contains("needs") && e.contains("limit"), "{e}");
}
