use super::*;

/// Payoff tables of two-agent, three-action matrix games; D is the set of optimal joint actions.
fn optimal_set(payoff: [[f64; 3]; 3]) -> Vec<bool> {
    let max = payoff
        .iter()
        .flatten()
        .copied()
        .fold(f64::NEG_INFINITY, f64::max);
    (0..9).map(|u| payoff[u % 3][u / 3] == max).collect()
}

const PENALTY: [[f64; 3]; 3] = [[10.0, 0.0, -10.0], [0.0, 2.0, 0.0], [-10.0, 0.0, 10.0]];
const CLIMBING: [[f64; 3]; 3] = [[11.0, -30.0, 0.0], [-30.0, 7.0, 6.0], [0.0, 0.0, 5.0]];
/// Both (a, a) and (a, b) are optimal: not strict equilibria of the virtual game.
const WEAK: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]];

/// Plays `steps` rounds; returns the joint actions played.
fn play(in_d: &[bool], seed: u64, biased: bool, uninformed: Uninformed, steps: usize) -> Vec<u32> {
    let space = JointSpace { agents: 2, own: 3 };
    let (m, k) = (12, 3);
    let mut rngs = [Stream::new(seed, 1), Stream::new(seed, 2)];
    let mut hist: Vec<(u32, u64)> = Vec::new();
    let mut out = Vec::new();
    for t in 0..steps as u64 {
        let recent: Vec<(u32, u64)> = hist.iter().rev().take(m).copied().collect();
        let mut u = 0;
        for (i, rng) in rngs.iter_mut().enumerate() {
            let d = Decision {
                space,
                agent: i,
                plays: &recent,
                m,
                k,
                in_d,
                uninformed,
            };
            let a = if biased {
                bap::bap(&d, rng)
            } else {
                bap::adaptive_play(&d, rng)
            };
            u = space.with_part(u, i, a);
        }
        hist.push((u, t));
        out.push(u);
    }
    out
}

fn locks(played: &[u32], in_d: &[bool], after: usize) -> bool {
    let tail = &played[after..];
    in_d[tail[0] as usize] && tail.iter().all(|&u| u == tail[0])
}

#[test]
fn bap_locks_onto_one_optimal_joint_action_in_every_seed() {
    for (name, game) in [("penalty", PENALTY), ("climbing", CLIMBING), ("weak", WEAK)] {
        let d = optimal_set(game);
        for uninformed in [Uninformed::Any, Uninformed::OwnPartOfD] {
            for seed in 0..100 {
                let p = play(&d, seed, true, uninformed, 600);
                assert!(
                    locks(&p, &d, 300),
                    "{name} {uninformed:?} seed {seed}: BAP did not lock on ({:?})",
                    &p[300..320]
                );
            }
        }
    }
}

#[test]
fn adaptive_play_without_the_bias_does_not_always_lock() {
    let d = optimal_set(WEAK);
    let failures = (0..100)
        .filter(|&seed| !locks(&play(&d, seed, false, Uninformed::Any, 600), &d, 300))
        .count();
    assert!(
        failures > 0,
        "AP locked on in all 100 seeds of a game with weak optima"
    );
}

/// Samples that no member of D completes leave every action at payoff 0: `any` then draws
/// from all own actions, `own-part-of-d` only from the parts that members of D use.
#[test]
fn uninformed_samples_fall_back_as_configured() {
    let space = JointSpace { agents: 2, own: 3 };
    let mut in_d = vec![false; 9];
    in_d[space.with_part(space.with_part(0, 0, 2), 1, 1) as usize] = true; // (2, 1)
    let plays: Vec<(u32, u64)> = (0..12).map(|t| (0u32, t)).collect(); // others always 0
    let mut seen = [[0usize; 3]; 2];
    for (n, uninformed) in [Uninformed::Any, Uninformed::OwnPartOfD]
        .into_iter()
        .enumerate()
    {
        let mut rng = Stream::new(9, n as u64);
        for _ in 0..300 {
            let d = Decision {
                space,
                agent: 0,
                plays: &plays,
                m: 12,
                k: 3,
                in_d: &in_d,
                uninformed,
            };
            seen[n][bap::bap(&d, &mut rng)] += 1;
        }
    }
    assert!(seen[0].iter().all(|&c| c > 50), "any: {:?}", seen[0]);
    assert_eq!(seen[1], [0, 0, 300], "own-part-of-d");
}

#[test]
fn k_above_m_over_n_plus_2_is_refused() {
    assert!(bap::check_k(3, 12, 2).is_ok());
    assert!(bap::check_k(4, 12, 2).unwrap_err().contains("m/(N+2)"));
    let e = Config::from_text(None, "x", &["abap.k=5".into()])
        .unwrap_err()
        .to_string();
    assert!(e.contains("abap.k"), "{e}");
}

/// ABAP on a small continuous-state team game: beliefs drift, D has two optimal joint actions.
#[test]
fn abap_coordinates_on_a_continuous_state_game() {
    for uninformed in [Uninformed::Any, Uninformed::OwnPartOfD] {
        let space = JointSpace { agents: 2, own: 2 };
        let in_d = [true, false, false, true]; // (0,0) and (1,1)
        let mut h = History::new(5000, Metric::L2);
        let mut rngs = [Stream::new(3, 1), Stream::new(3, 2)];
        let mut env = Stream::new(3, 0);
        let mut coordinated = 0;
        for t in 0..3000u64 {
            let b = env.uniform() as f32;
            let key = BeliefKey::from_pairs([(0, b), (1, 1.0 - b)]);
            let near: Vec<(u32, u64)> = h
                .nearest(&key, 12)
                .into_iter()
                .map(|n| (n.action, n.time))
                .collect();
            let mut u = 0;
            for (i, rng) in rngs.iter_mut().enumerate() {
                u = space.with_part(
                    u,
                    i,
                    bap::bap(
                        &Decision {
                            space,
                            agent: i,
                            plays: &near,
                            m: 12,
                            k: 3,
                            in_d: &in_d,
                            uninformed,
                        },
                        rng,
                    ),
                );
            }
            if t >= 2000 {
                coordinated += in_d[u as usize] as usize;
            }
            h.push(Play {
                key,
                action: u,
                time: t,
            });
        }
        // Independent uniform picks from D would coordinate on about half of the steps.
        assert!(
            coordinated >= 970,
            "ABAP ({uninformed:?}) coordinated on only {coordinated} of the last 1000 steps"
        );
    }
}

/// A scripted partner (`fixed`, `stubborn`) plays one member of D whatever happens; a BAP agent
/// beside it must settle on that member's completion, in every seed and from either side.
#[test]
fn bap_locks_onto_a_scripted_partners_convention() {
    use caql::learn::policy::{fixed_part, stubborn_part};
    let space = JointSpace { agents: 2, own: 3 };
    let (m, k) = (12, 3);
    for (name, game) in [("penalty", PENALTY), ("climbing", CLIMBING), ("weak", WEAK)] {
        let d = optimal_set(game);
        let q: Vec<f32> = (0..9).map(|u| game[u % 3][u / 3] as f32).collect();
        for stubborn in [false, true] {
            for partner in 0..2 {
                let me = 1 - partner;
                let own = if stubborn {
                    stubborn_part(space, partner, &q, &d)
                } else {
                    fixed_part(space, partner, &d)
                }
                .unwrap();
                for seed in 0..100 {
                    let mut rng = Stream::new(seed, 7);
                    let mut hist: Vec<(u32, u64)> = Vec::new();
                    for t in 0..400u64 {
                        let recent: Vec<(u32, u64)> = hist.iter().rev().take(m).copied().collect();
                        let a = bap::bap(
                            &Decision {
                                space,
                                agent: me,
                                plays: &recent,
                                m,
                                k,
                                in_d: &d,
                                uninformed: Uninformed::OwnPartOfD,
                            },
                            &mut rng,
                        );
                        hist.push((space.with_part(space.with_part(0, me, a), partner, own), t));
                    }
                    let played: Vec<u32> = hist.iter().map(|p| p.0).collect();
                    assert!(
                        locks(&played, &d, 200),
                        "{name}, stubborn {stubborn}, partner {partner}, seed {seed}: {:?}",
                        &played[200..220]
                    );
                }
            }
        }
        // The two conventions differ where D offers a choice.
        if name == "penalty" {
            assert_ne!(fixed_part(space, 0, &d), stubborn_part(space, 0, &q, &d));
        }
    }
}

/// D conflicts when two members' parts do not combine into members: the penalty game's two
/// optima do ((0,2) and (2,0) are not optimal), the weak game's do not (agent 1 plays 0 in both).
#[test]
fn conflicts_in_d_are_pairs_whose_parts_do_not_combine() {
    let space = JointSpace { agents: 2, own: 3 };
    let members = |d: Vec<bool>| -> Vec<u32> { (0..9).filter(|&u| d[u as usize]).collect() };
    assert!(space.conflict(&members(optimal_set(PENALTY))));
    assert!(!space.conflict(&members(optimal_set(WEAK))));
    assert!(!space.conflict(&members(optimal_set(CLIMBING))));
    // All four mixes of {0, 1} x {0, 1} present: no conflict; drop one: a conflict.
    let square: Vec<u32> = vec![0, 1, 3, 4];
    assert!(!space.conflict(&square));
    assert!(space.conflict(&[0, 4]));
    let three = JointSpace { agents: 3, own: 2 };
    assert!(!three.conflict(&(0..8).collect::<Vec<u32>>()));
    assert!(three.conflict(&[0, 7]));
}

#[test]
fn a_sole_optimal_joint_action_is_played_without_a_draw_or_a_play() {
    let space = JointSpace { agents: 2, own: 3 };
    let mut in_d = vec![false; 9];
    in_d[space.with_part(space.with_part(0, 0, 2), 1, 1) as usize] = true;
    // Plays none of whose samples complete into D, and no plays at all.
    let misleading: Vec<(u32, u64)> = (0..12).map(|t| (0, t)).collect();
    for plays in [&misleading[..], &[]] {
        for agent in 0..2 {
            let d = Decision {
                space,
                agent,
                plays,
                m: 12,
                k: 3,
                in_d: &in_d,
                uninformed: Uninformed::OwnPartOfD,
            };
            let mut rng = Stream::new(3, 0);
            let untouched = rng.clone();
            let (a, branch) = bap::bap_branch(&d, &mut rng);
            assert_eq!((a, branch), ([2, 1][agent], bap::Branch::Sole));
            assert_eq!(rng, untouched, "a sole member draws nothing");
            // Read literally, the uninformed case may play anything: BAP runs in full.
            let literal = Decision {
                uninformed: Uninformed::Any,
                ..d
            };
            assert_ne!(bap::bap_branch(&literal, &mut rng).1, bap::Branch::Sole);
        }
    }
}

/// A product set is exactly a D without a conflict: every subset of two agents' 4 x 4 joint
/// actions and of three agents' 2 x 2 x 2.
#[test]
fn product_sets_are_the_sets_without_a_conflict() {
    for space in [
        JointSpace { agents: 2, own: 4 },
        JointSpace { agents: 3, own: 2 },
    ] {
        let n = space.size();
        for set in 1u32..(1 << n) {
            let in_d: Vec<bool> = (0..n).map(|u| set >> u & 1 == 1).collect();
            let members: Vec<u32> = (0..n as u32).filter(|&u| in_d[u as usize]).collect();
            assert_eq!(
                space.product(&in_d),
                !space.conflict(&members),
                "{space:?}: D = {members:?}"
            );
        }
    }
}

/// With `abap.product = "own-part-of-d"`, a product set is played without the plays, always
/// inside D and drawing over all of it; a D with a conflict, or the default, runs BAP.
#[test]
fn product_sets_are_played_without_the_plays_when_asked() {
    use caql::abap::bap::{Branch, Product};
    use caql::config::{Method, Team};
    use caql::learn::policy::{Shared, Why, joint_action};
    let space = JointSpace { agents: 2, own: 4 };
    let team = Team::All(Method::Caql);
    let q = vec![0.0f32; 16];
    // {0, 2} x {1, 3}: agent 0's part is the least significant digit.
    let product: Vec<bool> = (0..16u32)
        .map(|u| [0, 2].contains(&(u % 4)) && [1, 3].contains(&(u / 4)))
        .collect();
    let conflict: Vec<bool> = (0..16u32).map(|u| u == 0 || u == 5).collect();
    let shared = |product| Shared {
        space,
        q: &q,
        delta: 0.0,
        plays: &[],
        m: 12,
        k: 3,
        uninformed: Uninformed::OwnPartOfD,
        product,
    };
    let mut rng: Vec<Stream> = (0..2).map(|i| Stream::new(9, i)).collect();
    let mut seen = std::collections::BTreeSet::new();
    for _ in 0..400 {
        let mut why = [Why::default(); 2];
        let s = shared(Product::OwnPartOfD);
        let u = joint_action(&team, &s, &product, None, &mut rng, &mut why);
        assert!(product[u as usize], "{u} is outside D");
        assert_eq!(why, [Why::Bap(Branch::Product); 2]);
        seen.insert(u);
        let bap = [Why::Bap(Branch::FewPlays); 2];
        let u = joint_action(&team, &s, &conflict, None, &mut rng, &mut why);
        assert_eq!(why, bap, "D = {{0, 5}} chose {u}");
        let s = shared(Product::Bap);
        let u = joint_action(&team, &s, &product, None, &mut rng, &mut why);
        assert_eq!(why, bap, "the default chose {u}");
    }
    assert_eq!(seen.len(), 4, "drew {seen:?} of D's four members");
}

#[test]
fn a_few_draws_are_the_whole_shuffles_draws() {
    // The stack path keeps only the places it moved; a slip in it would draw a repeat or
    // another sequence than the shuffle of all of 0..m.
    for m in 1..40usize {
        for k in 0..=m.min(20) {
            for seed in 0..8u64 {
                let (mut a, mut b) = (Stream::new(seed, 7), Stream::new(seed, 7));
                let few = bap::sample(m, k, &mut a);
                let whole = bap::sample_by_shuffle(m, k, &mut b);
                assert_eq!(&few[..], &whole[..], "m = {m}, k = {k}, seed = {seed}");
                assert_eq!(
                    a.below(1 << 20),
                    b.below(1 << 20),
                    "the streams moved alike"
                );
            }
        }
    }
}

/// A joint action's parts by shifts (a power-of-two number of own actions) and by divisions
/// (any other) are its digits in base `own`, agent 0 the lowest.
#[test]
fn parts_are_the_digits_of_the_joint_action_in_base_own() {
    for (agents, own) in [(2, 4), (3, 4), (2, 3), (3, 5), (2, 2), (1, 8)] {
        let space = JointSpace { agents, own };
        for u in 0..space.size() as u32 {
            let mut digits = Vec::new();
            let mut rest = u as usize;
            for _ in 0..agents {
                digits.push(rest % own);
                rest /= own;
            }
            for (i, &d) in digits.iter().enumerate() {
                assert_eq!(space.part(u, i), d, "own {own}, u {u}, agent {i}");
                for a in 0..own {
                    let mut want = digits.clone();
                    want[i] = a;
                    let w = want.iter().rev().fold(0, |x, &p| x * own + p) as u32;
                    assert_eq!(
                        space.with_part(u, i, a),
                        w,
                        "own {own}, u {u}, agent {i}, a {a}"
                    );
                }
            }
        }
    }
}
