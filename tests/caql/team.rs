use super::*;

#[test]
fn collision_rule_and_goal() {
    let g = game(2, CAMERA);
    // Robot 0 at cell 0 facing E, robot 1 at cell 1: forward would enter robot 1's cell.
    let x = g.encode(&[1, 4 + 3, 0, 0]);
    assert!(g.collides(&g.decode(x), 0 /* both forward */));
    let mut rng = Stream::new(1, 0);
    let (y, r, c, _) = g.step(x, 0, &mut rng);
    assert_eq!((y, r, c), (x, -10.0, true));
    assert!(
        !g.collides(&g.decode(x), 3 | (3 << 2)),
        "both staying never collides"
    );
    let goal = g.encode(&[4 * 2, 4 * 5, 0, 0]);
    assert!(g.is_goal(&g.decode(goal)));
}

#[test]
fn successors_sum_to_one_and_keep_cells_distinct() {
    for robots in [2, 3] {
        let g = game(robots, CAMERA);
        for x in 0..g.joint_states {
            let t = g.decode(x);
            if !g.valid(&t) {
                continue;
            }
            for u in 0..g.joint_actions {
                let mut s = 0.0;
                g.for_each_successor(x, u, |y, p| {
                    s += p;
                    assert!(g.valid(&g.decode(y)), "x {x} u {u} -> invalid {y}");
                });
                assert!((s - 1.0).abs() < 1e-12);
            }
        }
    }
}

#[test]
fn camera_readings_follow_their_likelihood() {
    let g = game(2, CAMERA);
    let mut rng = Stream::new(7, 0);
    let s = 4 + 2;
    let n = 200_000;
    let mut counts = vec![0usize; g.s1];
    for _ in 0..n {
        counts[g.observe_robot(s, &mut rng)] += 1;
    }
    for z in 0..g.s1 {
        let want = g.robot_likelihood(s, z);
        let got = counts[z] as f64 / n as f64;
        assert!(
            (got - want).abs() < 0.005,
            "z {z}: frequency {got}, likelihood {want}"
        );
    }
    let total: f64 = (0..g.s1).map(|z| g.robot_likelihood(s, z)).sum();
    assert!((total - 1.0).abs() < 1e-12);
}
