use super::*;

/// The index answers `q` as a full scan does, for a few answer sizes.
fn answers_as_a_scan(h: &History, q: &BeliefKey, what: std::fmt::Arguments) {
    for m in [1, 12, 40] {
        assert_eq!(h.nearest(q, m), h.nearest_scan(q, m), "{what} m {m}");
    }
}

fn random_key(rng: &mut Stream, states: u32) -> BeliefKey {
    let len = 1 + rng.below(caql::abap::key::KEY_LEN);
    let mut pairs: Vec<(u32, f32)> = Vec::new();
    while pairs.len() < len {
        let x = rng.below(states as usize) as u32;
        if !pairs.iter().any(|p| p.0 == x) {
            // Coarse values so that equal distances (ties) really occur.
            pairs.push((x, (1 + rng.below(8)) as f32 / 8.0));
        }
    }
    BeliefKey::from_pairs(pairs)
}

/// The distance sums its terms in joint-state order, a state one key lacks counting as 0 there:
/// the same bits as that sum written out, which the search's answers and the runs' bits rest on.
#[test]
fn distance_sums_terms_in_state_order() {
    let mut rng = Stream::new(11, 0);
    // Fine probabilities, unlike `random_key`'s eighths, whose sums are exact in any order:
    // these round, so a sum in another order gives other bits.
    let fine_key = |rng: &mut Stream| {
        let coarse = random_key(rng, 24);
        BeliefKey::from_pairs(coarse.entries().map(|(x, _)| (x, rng.uniform() as f32)))
    };
    for metric in [Metric::L2, Metric::L1] {
        for _ in 0..5000 {
            let (a, b) = (fine_key(&mut rng), fine_key(&mut rng));
            let mut states: Vec<u32> = a.entries().chain(b.entries()).map(|e| e.0).collect();
            states.sort_unstable();
            states.dedup();
            let sum = states.iter().fold(0.0f64, |s, &x| {
                let d = a.get(x) as f64 - b.get(x) as f64;
                s + match metric {
                    Metric::L2 => d * d,
                    Metric::L1 => d.abs(),
                }
            });
            assert_eq!(
                metric.distance(&a, &b).to_bits(),
                sum.to_bits(),
                "{a:?} {b:?}"
            );
        }
    }
}

#[test]
fn index_answers_equal_a_full_scan() {
    for metric in [Metric::L2, Metric::L1] {
        let mut rng = Stream::new(5, 0);
        let mut h = History::new(700, metric);
        for t in 0..2000u64 {
            h.push(Play {
                key: random_key(&mut rng, 30),
                action: rng.below(16) as u32,
                time: t / 3,
            });
            if t % 97 == 0 || t > 1900 {
                let q = random_key(&mut rng, 30);
                answers_as_a_scan(&h, &q, format_args!("metric {metric:?} t {t}"));
            }
        }
    }
}

#[test]
fn a_million_plays_stay_fast_and_exact() {
    let mut rng = Stream::new(9, 0);
    let mut h = History::new(1_000_000, Metric::L2);
    for t in 0..1_000_000u64 {
        let mut pairs = vec![(rng.below(5000) as u32, 0.5 + rng.uniform() as f32 * 0.4)];
        let other = (pairs[0].0 + 1 + rng.below(3) as u32, 0.05f32);
        pairs.push(other);
        h.push(Play {
            key: BeliefKey::from_pairs(pairs),
            action: 0,
            time: t,
        });
    }
    let started = std::time::Instant::now();
    let queries: Vec<BeliefKey> = (0..2000)
        .map(|_| {
            BeliefKey::from_pairs([(rng.below(5000) as u32, 0.5 + rng.uniform() as f32 * 0.4)])
        })
        .collect();
    let answers: Vec<_> = queries.iter().map(|q| h.nearest(q, 12)).collect();
    eprintln!("2000 queries over 10^6 plays: {:?}", started.elapsed());
    for (q, a) in queries.iter().zip(&answers).take(20) {
        assert_eq!(*a, h.nearest_scan(q, 12));
    }
}

/// A belief-like key: a mode near `centre` with most of the mass, and a tail around it.
fn peaked_key(rng: &mut Stream, centre: u32, len: usize) -> BeliefKey {
    let mut pairs: Vec<(u32, f32)> = vec![(centre, 0.3 + 0.6 * rng.uniform() as f32)];
    while pairs.len() < len {
        let x = centre + 1 + rng.below(40) as u32;
        if !pairs.iter().any(|p| p.0 == x) {
            pairs.push((x, 0.01 + 0.1 * rng.uniform() as f32));
        }
    }
    BeliefKey::from_pairs(pairs)
}

#[test]
fn index_answers_equal_a_full_scan_on_concentrated_beliefs() {
    // Queries close to the plays (copies, perturbed copies, repeats) make the search stop after
    // the first lists; far and unseen queries make it walk them all and visit the plays that
    // share nothing.
    for metric in [Metric::L2, Metric::L1] {
        let mut rng = Stream::new(17, 0);
        let mut h = History::new(3000, metric);
        let mut kept: Vec<BeliefKey> = Vec::new();
        for t in 0..6000u64 {
            let key = if t % 5 == 0 && !kept.is_empty() {
                kept[rng.below(kept.len())]
            } else {
                let (c, len) = (rng.below(200) as u32, 1 + rng.below(16));
                peaked_key(&mut rng, c, len)
            };
            kept.push(key);
            h.push(Play {
                key,
                action: rng.below(16) as u32,
                time: t / 7,
            });
            if t % 53 == 0 || t > 5950 {
                let mut near = kept[rng.below(kept.len())];
                let i = rng.below(near.len as usize);
                near.p[i] *= 0.9;
                let (c, far) = (rng.below(200) as u32, 5000 + rng.below(50) as u32);
                let queries = [
                    kept[rng.below(kept.len())],
                    near,
                    peaked_key(&mut rng, c, 16),
                    peaked_key(&mut rng, far, 8),
                ];
                for q in &queries {
                    answers_as_a_scan(&h, q, format_args!("metric {metric:?} t {t}"));
                }
            }
        }
    }
}

#[test]
fn a_tiny_tail_of_the_query_is_not_lost_to_rounding() {
    // q's tail (3e-9 on c) vanishes when |q| is formed (0.5 + 9e-18 rounds to 0.5), yet it
    // brings P nearer by 3e-9, more than the search's margin: a bound on what the lists not
    // walked can add must not be computed by subtracting from |q|.
    let key = |pairs: &[(u32, f32)]| BeliefKey::from_pairs(pairs.iter().copied());
    for metric in [Metric::L2, Metric::L1] {
        let mut h = History::new(10, metric);
        for (t, k) in [key(&[(1, 0.5), (2, 0.5)]), key(&[(1, 0.5), (3, 0.5)])]
            .into_iter()
            .enumerate()
        {
            h.push(Play {
                key: k,
                action: 0,
                time: t as u64,
            });
        }
        let q = key(&[(1, 0.5), (2, 0.5), (3, 3e-9)]);
        for m in [1, 2, 3] {
            assert_eq!(h.nearest(&q, m), h.nearest_scan(&q, m), "{metric:?} m {m}");
        }
    }
}

#[test]
fn many_copies_of_a_key_apart_from_the_query_answer_as_a_scan() {
    // Hundreds of plays of a few keys (as after resets), times out of arrival order, and
    // queries that share no state with most of them: the search takes at most m of each key
    // apart from the query, and must still pick the latest ones.
    let mut rng = Stream::new(11, 0);
    let copies = [
        BeliefKey::from_pairs([(1, 0.25), (2, 0.25), (3, 0.25), (4, 0.25)]),
        BeliefKey::from_pairs([(5, 0.25), (6, 0.25), (7, 0.25), (8, 0.25)]),
        BeliefKey::from_pairs([(9, 0.5), (10, 0.5)]),
    ];
    for metric in [Metric::L2, Metric::L1] {
        let mut h = History::new(900, metric);
        for t in 0..3000u64 {
            let key = if rng.below(5) == 0 {
                random_key(&mut rng, 40)
            } else {
                copies[rng.below(copies.len())]
            };
            h.push(Play {
                key,
                action: 0,
                time: rng.below(50) as u64,
            });
            if t % 61 == 0 || t > 2950 {
                let q = BeliefKey::from_pairs([(30 + rng.below(10) as u32, 1.0)]);
                let near = random_key(&mut rng, 40);
                for q in [&q, &near, &copies[0]] {
                    answers_as_a_scan(&h, q, format_args!("{metric:?} t {t}"));
                }
            }
        }
    }
}

#[test]
fn a_key_is_the_largest_entries_ties_to_the_lower_state() {
    let mut rng = Stream::new(11, 0);
    for _ in 0..1000 {
        // Past 256 entries the selection works on the heap.
        let n = rng.below(300);
        let idx: Vec<u32> = (0..n as u32).map(|i| i * 3 + rng.below(3) as u32).collect();
        // Coarse values so that ties at the cut really occur.
        let p: Vec<f32> = (0..n).map(|_| rng.below(6) as f32 / 5.0).collect();
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| p[b].total_cmp(&p[a]).then(idx[a].cmp(&idx[b])));
        order.truncate(caql::abap::key::KEY_LEN);
        let want = BeliefKey::from_pairs(order.iter().map(|&i| (idx[i], p[i])));
        assert_eq!(BeliefKey::top(&idx, &p), want, "idx {idx:?} p {p:?}");
    }
}

#[test]
fn a_query_far_from_every_play_is_answered_from_the_light_plays() {
    // Concentrated plays whose tails spread over states 0..120, broad (light) plays, some of
    // them many copies of one key, and queries concentrated where no play is, with tails on
    // the busy states: the walk stops after the first list and measures the light plays, which
    // may share states with the query.
    let mut rng = Stream::new(23, 0);
    let tail = |rng: &mut Stream, pairs: &mut Vec<(u32, f32)>, len: usize, p: f32| {
        while pairs.len() < len {
            let x = rng.below(120) as u32;
            if !pairs.iter().any(|e| e.0 == x) {
                pairs.push((x, p * (1.0 + rng.uniform() as f32)));
            }
        }
    };
    let initial = BeliefKey::from_pairs((0..16).map(|x| (x, 1.0 / 4000.0)));
    for metric in [Metric::L2, Metric::L1] {
        let mut h = History::new(2500, metric);
        for t in 0..5000u64 {
            let key = match rng.below(10) {
                0..=2 => initial,
                3 => {
                    let (mut pairs, p) = (Vec::new(), 0.01 + 0.03 * rng.uniform() as f32);
                    tail(&mut rng, &mut pairs, 16, p);
                    BeliefKey::from_pairs(pairs)
                }
                _ => {
                    let mut pairs = vec![(200 + rng.below(300) as u32, 0.97)];
                    tail(&mut rng, &mut pairs, 16, 0.002);
                    BeliefKey::from_pairs(pairs)
                }
            };
            h.push(Play {
                key,
                action: 0,
                time: rng.below(400) as u64,
            });
            if t % 41 == 0 || t > 4950 {
                let mut pairs = vec![(1000 + rng.below(50) as u32, 0.96)];
                tail(&mut rng, &mut pairs, 16, 0.002);
                let q = BeliefKey::from_pairs(pairs);
                answers_as_a_scan(&h, &q, format_args!("{metric:?} t {t}"));
            }
        }
    }
}

/// A belief split between two states, like a robot seen at one of two cells: most plays hold
/// those states only in their tails (some of them broad, so near anything broad), and the
/// nearest ones may hold one of them in the tail and the other high.
#[test]
fn a_split_query_among_plays_holding_its_states_in_their_tails_answers_as_a_scan() {
    let (a, b) = (7u32, 11u32);
    for metric in [Metric::L2, Metric::L1] {
        let mut rng = Stream::new(23, 0);
        let mut h = History::new(2500, metric);
        let tail = |rng: &mut Stream| 0.001 + 0.06 * rng.uniform() as f32;
        for t in 0..3000u64 {
            let mode = 20 + rng.below(30) as u32;
            let pairs = match t % 10 {
                // Both split states in the tail, the mass elsewhere.
                0..=3 => vec![(a, tail(&mut rng)), (b, tail(&mut rng)), (mode, 0.8)],
                // Both in the tail of a broad belief, which lies near anything broad.
                4..=7 => {
                    let mut v = vec![(a, tail(&mut rng)), (b, tail(&mut rng))];
                    v.extend((0..10).map(|k| (60 + 3 * k + rng.below(3) as u32, tail(&mut rng))));
                    v
                }
                // One split state in the tail, the other high.
                8 => vec![
                    (a, tail(&mut rng)),
                    (b, 0.3 + 0.5 * rng.uniform() as f32),
                    (mode, 0.2),
                ],
                _ => vec![
                    (a, 0.3 + 0.5 * rng.uniform() as f32),
                    (b, tail(&mut rng)),
                    (mode, 0.2),
                ],
            };
            h.push(Play {
                key: BeliefKey::from_pairs(pairs),
                action: rng.below(16) as u32,
                time: t / 5,
            });
        }
        for i in 0..300 {
            let (pa, pb) = (
                0.3 + 0.4 * rng.uniform() as f32,
                0.25 + 0.3 * rng.uniform() as f32,
            );
            let mut pairs = vec![(a, pa), (b, pb)];
            if i % 2 == 0 {
                pairs.push((20 + rng.below(30) as u32, 0.05));
            }
            let q = BeliefKey::from_pairs(pairs);
            answers_as_a_scan(&h, &q, format_args!("metric {metric:?} query {i}"));
        }
    }
}

#[test]
fn the_search_counts_its_work() {
    // Forty plays at one state, one query there: the walk reads that one list whole and stops,
    // having met each play once, and the forty share one key, measured once.
    let mut h = History::new(100, Metric::L2);
    for t in 0..40u64 {
        h.push(Play {
            key: BeliefKey::from_pairs([(7, 0.5)]),
            action: t as u32 % 4,
            time: t,
        });
    }
    let mut w = Scratch::default();
    let q = BeliefKey::from_pairs([(7, 0.5)]);
    assert_eq!(h.nearest_in(&q, 12, &mut w), h.nearest_scan(&q, 12));
    let c = w.counts;
    assert_eq!(
        (c.queries, c.lists, c.postings, c.met),
        (1, 1, 40, 40),
        "{c:?}"
    );
    assert_eq!(
        (c.walked_all, c.light_stops, c.loose, c.light),
        (1, 0, 0, 0),
        "{c:?}"
    );
    assert_eq!(c.distances, 1, "{c:?}");
    assert_eq!(c.candidates, 40, "{c:?}");
    // The counts add up over the queries of one work space.
    h.nearest_in(&BeliefKey::from_pairs([(8, 1.0)]), 12, &mut w);
    assert_eq!((w.counts.queries, w.counts.lists), (2, 2), "{:?}", w.counts);
    assert_eq!(w.counts.postings, 40, "state 8 has no list: {:?}", w.counts);
}

/// The approximate search's answer against the exact one on the same history and query.
fn approximate_answer_is_sound(h: &History, q: &BeliefKey, m: usize, metric: Metric) {
    let mut w = Scratch::default();
    let exact = h.nearest(q, m);
    let approx = h.nearest_approx_in(q, m, &mut w);
    assert_eq!(
        approx.len(),
        exact.len(),
        "as many plays as the exact answer"
    );
    let mut slots: Vec<u32> = approx.iter().map(|n| n.slot).collect();
    slots.sort_unstable();
    slots.dedup();
    assert_eq!(slots.len(), approx.len(), "no play twice");
    assert!(approx.windows(2).all(|p| p[0] <= p[1]), "nearest first");
    for (a, e) in approx.iter().zip(&exact) {
        let key = &h.play(a.slot).key;
        let d = metric.distance(q, key);
        assert!((a.dist - d).abs() < 1e-9, "its distance {} is {d}", a.dist);
        // The exact answer is the nearest possible at every rank.
        assert!(
            a.dist >= e.dist - 1e-9,
            "approximate {} nearer than exact {}",
            a.dist,
            e.dist
        );
    }
    let fell_back = approx == exact;
    let shares = |k: &BeliefKey| k.entries().any(|(x, _)| q.get(x) > 0.0);
    assert!(
        fell_back || approx.iter().all(|a| shares(&h.play(a.slot).key)),
        "an answer drawn from the plays that hold the query's states"
    );
}

#[test]
fn the_approximate_search_answers_from_the_newest_plays_near_the_mode() {
    for metric in [Metric::L2, Metric::L1] {
        let mut rng = Stream::new(23, 0);
        let mut h = History::new(3000, metric);
        let mut kept: Vec<BeliefKey> = Vec::new();
        for t in 0..6000u64 {
            let (c, len) = (rng.below(200) as u32, 1 + rng.below(16));
            let key = peaked_key(&mut rng, c, len);
            kept.push(key);
            h.push(Play {
                key,
                action: rng.below(16) as u32,
                time: t / 7,
            });
            if t % 61 == 0 {
                let (c, far) = (rng.below(200) as u32, 5000 + rng.below(50) as u32);
                for q in [
                    kept[rng.below(kept.len())],
                    peaked_key(&mut rng, c, 16),
                    peaked_key(&mut rng, far, 8),
                ] {
                    approximate_answer_is_sound(&h, &q, 12, metric);
                }
            }
        }
        // The newest play's own key is its own nearest play, at distance 0.
        let newest = *kept.last().unwrap();
        let a = h.nearest_approx_in(&newest, 12, &mut Scratch::default());
        assert_eq!(a[0].dist, 0.0);
        assert_eq!(h.play(a[0].slot).key, newest);
        // A query whose states no play holds gets the exact answer.
        let far = peaked_key(&mut rng, 9000, 4);
        assert_eq!(
            h.nearest_approx_in(&far, 12, &mut Scratch::default()),
            h.nearest(&far, 12)
        );
    }
}

#[test]
fn the_approximate_search_is_exact_where_it_reads_every_play() {
    // Fewer plays than it reads, every one holding the query's mode in the query's bucket:
    // it measures them all, so it keeps the exact answer's plays, in its order.
    let mut rng = Stream::new(29, 0);
    let mut h = History::new(100, Metric::L2);
    for t in 0..40u64 {
        let len = 1 + rng.below(8);
        let mut key = peaked_key(&mut rng, 7, len);
        key.p[0] = 0.80 + 0.01 * rng.uniform() as f32;
        h.push(Play {
            key,
            action: rng.below(16) as u32,
            time: t,
        });
    }
    for _ in 0..20 {
        let mut q = peaked_key(&mut rng, 7, 6);
        q.p[0] = 0.805;
        let slots =
            |a: Vec<caql::abap::history::Near>| a.iter().map(|n| n.slot).collect::<Vec<_>>();
        assert_eq!(
            slots(h.nearest_approx_in(&q, 12, &mut Scratch::default())),
            slots(h.nearest(&q, 12))
        );
    }
}

/// Equal keys of one time tie, and the latest to arrive wins: before the history is full,
/// as it turns over, and just after each wrap. The expected order is the pushes' own, not the
/// history's bookkeeping, so a wrong arrival number for any slot fails here.
#[test]
fn ties_of_one_time_go_to_the_latest_arrival_as_the_history_turns_over() {
    let key = BeliefKey::from_pairs([(3, 0.75), (4, 0.25)]);
    let near = BeliefKey::from_pairs([(3, 0.5), (4, 0.5)]);
    let mut h = History::new(7, Metric::L2);
    for pushed in 1..=30u32 {
        h.push(Play {
            key,
            action: pushed - 1,
            time: 5,
        });
        let held = (pushed as usize).min(7);
        for m in [1, 4, 7, 9] {
            let want: Vec<u32> = (0..pushed).rev().take(m.min(held)).collect();
            for (how, got) in [
                ("exact", h.nearest(&near, m)),
                ("scan", h.nearest_scan(&near, m)),
                (
                    "approximate",
                    h.nearest_approx_in(&near, m, &mut Default::default()),
                ),
            ] {
                let seqs: Vec<u64> = got.iter().map(|n| n.seq).collect();
                let got: Vec<u32> = got.iter().map(|n| n.action).collect();
                assert_eq!(got, want, "{how}, {pushed} pushed, m {m}");
                let want_seqs: Vec<u64> = want.iter().map(|&a| a as u64 + 1).collect();
                assert_eq!(
                    seqs, want_seqs,
                    "{how} arrival numbers, {pushed} pushed, m {m}"
                );
            }
        }
    }
}

/// The searches' asks ahead (`ask_for_lists`, `ask_for_place`) only hint at memory: at any
/// place, a state never held, one far beyond the largest held, a bucket shorter than the
/// postings asked for, an empty history, they neither fail nor change an answer.
#[test]
fn asking_ahead_for_any_place_changes_no_answer() {
    let mut rng = Stream::new(21, 0);
    let empty = History::new(50, Metric::L2);
    let q = random_key(&mut rng, 30);
    for place in [0, q.search_place(), u64::MAX] {
        empty.ask_for_lists(place);
        empty.ask_for_place(place, 12);
    }
    let mut h = History::new(300, Metric::L2);
    for t in 0..700u64 {
        h.push(Play {
            key: random_key(&mut rng, 30),
            action: rng.below(16) as u32,
            time: t / 4,
        });
    }
    let queries: Vec<BeliefKey> = (0..40).map(|_| random_key(&mut rng, 40)).collect();
    let before: Vec<_> = queries.iter().map(|q| h.nearest(q, 12)).collect();
    let far = (u32::MAX as u64) << 32 | 0.5f32.to_bits() as u64;
    for q in &queries {
        for place in [
            q.search_place(),
            far,
            (35u64 << 32) | 1.0f32.to_bits() as u64,
        ] {
            for m in [1, 12, 1000] {
                h.ask_for_lists(place);
                h.ask_for_place(place, m);
            }
        }
    }
    let after: Vec<_> = queries.iter().map(|q| h.nearest(q, 12)).collect();
    assert_eq!(before, after);
}
