use super::*;

fn check(file: &str, scenario_id: &str) {
    let Some(dir) = benchmarks() else { return };
    let p = Pomdp::read(&dir.join(file)).unwrap();
    let map = scenario::load_map(scenario_id).unwrap();
    let g = navigation::file_model(&map);
    let (dt, dobs) = navigation::max_difference(&p, &g).expect("same shape");
    assert!(
        dt <= 1e-9 && dobs <= 1e-9,
        "{file}: T differs by {dt}, O by {dobs}"
    );
}

#[test]
fn mit() {
    check("mit.POMDP", "mit");
}
#[test]
fn pentagon() {
    check("pentagon.POMDP", "pentagon");
}
#[test]
fn cit() {
    check("cit.POMDP", "cit");
}
#[test]
fn suny() {
    check("sunysb.POMDP", "suny");
}

#[test]
fn a_changed_map_no_longer_matches() {
    let Some(dir) = benchmarks() else { return };
    let p = Pomdp::read(&dir.join("mit.POMDP")).unwrap();
    let mut map = scenario::load_map("mit").unwrap();
    let l = map.links.pop().unwrap();
    map = Map::new(
        map.name,
        map.cells,
        map.links,
        map.robots,
        map.declare,
        map.at,
    )
    .unwrap();
    let (dt, _) = navigation::max_difference(&p, &navigation::file_model(&map)).unwrap();
    assert!(dt > 0.5, "removing link {l:?} must change T");
}

#[test]
fn import_round_trips_and_refuses_other_families() {
    let Some(dir) = benchmarks() else { return };
    let p = Pomdp::read(&dir.join("pentagon.POMDP")).unwrap();
    let mut m = caql::model::import::import(&p).unwrap();
    m.name = "PENTAGON".into();
    let back = Map::parse(&m.to_text("x"), Path::new("x")).unwrap();
    assert_eq!(back.to_text("x"), m.to_text("x"));
    let hall = Pomdp::read(&dir.join("hallway.POMDP")).unwrap();
    assert!(
        caql::model::import::import(&hall)
            .unwrap_err()
            .contains("not a navigation model")
    );
}

#[test]
fn stand_ins_are_of_the_family() {
    for id in ["isr", "cmu", "isr-follow", "cmu-follow"] {
        let m = scenario::load_map(id).unwrap();
        assert!(m.name.contains('*'));
        let g = navigation::file_model(&m);
        for a in 0..4 {
            for s in 0..g.states() {
                let row: f64 = (0..g.states()).map(|y| g.trans(a, s, y)).sum();
                assert!((row - 1.0).abs() < 1e-12);
            }
        }
    }
    assert!((40..=46).contains(&scenario::load_map("isr").unwrap().cells));
    assert!((125..=140).contains(&scenario::load_map("cmu-follow").unwrap().cells));
    assert!((85..=100).contains(&scenario::load_map("cmu").unwrap().cells));
}
