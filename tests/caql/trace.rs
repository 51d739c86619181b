//! `caql trace` and `caql render`: traces agree with the protocol, pictures put the robots
//! where their cells are drawn, bitmaps carry their text, and the page plays in a browser.

use super::*;
use caql::config::{Method, Rule, Team};
use caql::learn::eval::evaluate_watched;
use caql::learn::train;
use caql::trace::{Header, Keep, Line, Recorder};
use std::process::Command;

fn header() -> Header {
    Header {
        caql_version: "t".into(),
        scenario: "small".into(),
        map_name: "small".into(),
        map_text: String::new(),
        robots: 2,
        team: "caql".into(),
        horizon: 40,
        eval_seed: 1,
        gamma: 0.95,
        learnt_transitions: 0,
        delta: 0.0,
    }
}

fn trials_of(lines: &[Line]) -> Vec<caql::trace::Trial> {
    lines
        .iter()
        .filter_map(|l| match l {
            Line::Trial(t) => Some(*t),
            _ => None,
        })
        .collect()
}

/// A short CAQL run on the small map, and its config set for `trials` trials of 40 steps.
fn small_run(trials: usize) -> (Arc<TeamGame>, Config, train::Trained) {
    let g = game(2, CAMERA);
    let mut c = Config::default();
    c.learn.transitions = 3000;
    c.learn.envs = 4;
    c.abap.history = 400;
    c.eval.trials = trials;
    c.eval.horizon = 40;
    let t = train::train(&c, &g, &Device::Cpu, &mut |_, _| {}).unwrap();
    (g, c, t)
}

/// Trial i of a trace is trial i of the protocol, across batches and with a history that the
/// trials extend.
#[test]
fn a_trace_agrees_with_the_evaluation() {
    let (g, mut c, t) = small_run(23);
    c.eval.batch = 7;
    for (history, team) in [
        (caql::config::EvalHistory::Frozen, Team::All(Method::Caql)),
        (caql::config::EvalHistory::Extend, Team::All(Method::Caql)),
        (
            caql::config::EvalHistory::Frozen,
            Team::Rules(vec![Rule::Caql, Rule::Random]),
        ),
    ] {
        c.eval.history = history;
        let stats = judge(&c, &g, &team, &t);
        let mut rec = Recorder::new(
            g.clone(),
            vec!["caql".into(); 2],
            header(),
            Keep::All,
            0,
            usize::MAX,
        );
        evaluate_watched(
            &c,
            &g,
            &team,
            &t.theta,
            &t.history,
            t.transitions,
            &Device::Cpu,
            &mut |_, _| {},
            &mut rec,
        )
        .unwrap();
        let trials = trials_of(&rec.lines);
        assert_eq!(trials.len(), 23);
        // The evaluation skips the search where D_t holds one joint action, the trace does
        // not: these steps are where the two could part.
        let sole = rec
            .lines
            .iter()
            .filter_map(|l| match l {
                Line::Step(s) => Some(s.choices.iter().filter(|c| c.why == "sole").count()),
                _ => None,
            })
            .sum::<usize>();
        assert!(sole > 0, "no step with a sole optimal joint action");
        assert!(trials.iter().enumerate().all(|(i, tr)| tr.trial == i));
        let wins = trials.iter().filter(|t| t.success).count();
        assert_eq!(
            wins as f64 / 23.0,
            stats.success,
            "{history:?} {}",
            team.name()
        );
        let mean = trials.iter().map(|t| t.discounted_return).sum::<f64>() / 23.0;
        assert!(
            (mean - stats.mean_return).abs() < 1e-12,
            "{mean} vs {}",
            stats.mean_return
        );
        // Each step line's reward, discounted, adds up to its trial's return.
        for tr in &trials {
            let ret: f64 = rec
                .lines
                .iter()
                .filter_map(|l| match l {
                    Line::Step(s) if s.trial == tr.trial => {
                        Some(s.reward * 0.95f64.powi(s.t as i32))
                    }
                    _ => None,
                })
                .sum();
            assert!((ret - tr.discounted_return).abs() < 1e-9);
        }
        // Only the failures, from trial 5 on, at most 3.
        let mut failed = Recorder::new(
            g.clone(),
            vec!["caql".into(); 2],
            header(),
            Keep::Failed,
            5,
            3,
        );
        evaluate_watched(
            &c,
            &g,
            &team,
            &t.theta,
            &t.history,
            t.transitions,
            &Device::Cpu,
            &mut |_, _| {},
            &mut failed,
        )
        .unwrap();
        let want: Vec<usize> = trials
            .iter()
            .filter(|t| !t.success && t.trial >= 5)
            .map(|t| t.trial)
            .take(3)
            .collect();
        assert_eq!(
            trials_of(&failed.lines)
                .iter()
                .map(|t| t.trial)
                .collect::<Vec<_>>(),
            want
        );
    }
}

use super::cli::{caql as caql_bin, scratch};

/// A short ISR* run and a trace of its first two trials.
fn traced(dir: &Path) -> PathBuf {
    trace_of(
        dir,
        &["learn.transitions=4000", "learn.envs=8"],
        &["--trials", "2", "--set", "eval.horizon=12"],
    )
}

/// An ISR* run trained with `sets` (`--set` each), then traced with `trace_args`.
fn trace_of(dir: &Path, sets: &[&str], trace_args: &[&str]) -> PathBuf {
    let run = dir.join("run");
    let mut train = vec![
        "train",
        "configs/isr.toml",
        "-o",
        run.to_str().unwrap(),
        "--quiet",
    ];
    sets.iter().for_each(|s| train.extend(["--set", s]));
    let (code, _, err) = caql_bin(&train);
    assert_eq!(code, 0, "{err}");
    let out = dir.join("t.jsonl");
    let mut trace = vec!["trace", run.to_str().unwrap(), "-o", out.to_str().unwrap()];
    trace.extend(trace_args);
    let (code, _, err) = caql_bin(&trace);
    assert_eq!(code, 0, "{err}");
    out
}

fn dark_pixels(img: &image::RgbImage, x0: u32, y0: u32, x1: u32, y1: u32) -> usize {
    let mut n = 0;
    for y in y0..y1.min(img.height()) {
        for x in x0..x1.min(img.width()) {
            let p = img.get_pixel(x, y).0;
            n += (p.iter().map(|&v| v as u32).sum::<u32>() < 3 * 120) as usize;
        }
    }
    n
}

#[test]
fn a_rendered_step_puts_the_robots_on_their_cells_and_carries_text() {
    let dir = scratch("render");
    let trace = traced(&dir);
    let (head, steps, trials) = caql::trace::read(&trace).unwrap();
    assert_eq!(trials.len(), 2);
    let map = Map::parse(&head.map_text, Path::new("header")).unwrap();
    let board = caql::picture::Board::new(&map).unwrap();
    let png = dir.join("s.png");
    let (code, _, err) = caql_bin(&[
        "render",
        trace.to_str().unwrap(),
        "--trial",
        "0",
        "--steps",
        "6",
        "-o",
        png.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let img = image::open(&png).unwrap().to_rgb8();
    let s = steps.iter().find(|s| s.trial == 0 && s.t == 6).unwrap();
    for (i, p) in s.poses.iter().enumerate() {
        let (x, y) = board.robot_center(p.cell, i, 2);
        let px = img
            .get_pixel(x as u32, (y + caql::picture::CAPTION) as u32)
            .0;
        let want = caql::picture::ROBOT_RGB[i];
        assert_eq!((px[0], px[1], px[2]), want, "robot {i} at cell {}", p.cell);
        // No disc of that robot in a cell it is not in.
        let other = (0..map.cells)
            .find(|&c| s.poses.iter().all(|q| q.cell != c))
            .unwrap();
        let (x, y) = board.robot_center(other, i, 2);
        let px = img
            .get_pixel(x as u32, (y + caql::picture::CAPTION) as u32)
            .0;
        assert_ne!((px[0], px[1], px[2]), want);
    }
    // The caption's text is drawn: dark pixels where a blank picture has none.
    assert!(dark_pixels(&img, 0, 0, 300, 26) > 100, "no caption text");
    let blank = image::RgbImage::from_pixel(300, 26, image::Rgb([255, 255, 255]));
    assert_eq!(dark_pixels(&blank, 0, 0, 300, 26), 0);
    // A gif has one frame per step; a strip of steps is one wide svg.
    let gif = dir.join("a.gif");
    let (code, _, err) = caql_bin(&[
        "render",
        trace.to_str().unwrap(),
        "--trial",
        "1",
        "-o",
        gif.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    use image::AnimationDecoder;
    let frames = image::codecs::gif::GifDecoder::new(std::fs::File::open(&gif).unwrap())
        .unwrap()
        .into_frames()
        .count();
    assert_eq!(frames, steps.iter().filter(|s| s.trial == 1).count());
    let svg = dir.join("strip.svg");
    let (code, _, err) = caql_bin(&[
        "render",
        trace.to_str().unwrap(),
        "--steps",
        "0..3",
        "-o",
        svg.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(
        std::fs::read_to_string(&svg)
            .unwrap()
            .contains("trial 0 step 2")
    );
}

/// A learning curve's PNG holds its title, axis labels and tick labels.
#[test]
fn plot_pngs_carry_their_words() {
    let dir = scratch("plot");
    let run = dir.join("run");
    let (code, _, err) = caql_bin(&[
        "train",
        "configs/isr.toml",
        "-o",
        run.to_str().unwrap(),
        "--quiet",
        "--set",
        "learn.transitions=3000",
        "--set",
        "learn.log_every=500",
    ]);
    assert_eq!(code, 0, "{err}");
    let (code, _, err) = caql_bin(&[
        "plot",
        run.to_str().unwrap(),
        "-o",
        dir.join("c").to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let img = image::open(dir.join("c.png")).unwrap().to_rgb8();
    // Title band, and the y tick-label band left of the axis.
    assert!(dark_pixels(&img, 200, 0, 600, 45) > 150, "no title");
    assert!(dark_pixels(&img, 0, 60, 85, 440) > 150, "no tick labels");
}

#[test]
fn the_page_plays_every_step_in_a_headless_browser() {
    let chromium = ["/usr/bin/chromium", "/usr/bin/chromium-browser"]
        .into_iter()
        .find(|p| Path::new(p).exists());
    let Some(chromium) = chromium else {
        if std::env::var("CAQL_REQUIRE_CHROMIUM").as_deref() == Ok("1") {
            panic!("CAQL_REQUIRE_CHROMIUM=1 but no Chromium at /usr/bin/chromium");
        }
        eprintln!("skipped: no Chromium at /usr/bin/chromium (.ci/run installs it)");
        return;
    };
    let dir = scratch("html");
    let trace = traced(&dir);
    let (_, steps, _) = caql::trace::read(&trace).unwrap();
    let n = steps.iter().filter(|s| s.trial == 0).count();
    let page = dir.join("p.html");
    let (code, _, err) = caql_bin(&[
        "render",
        trace.to_str().unwrap(),
        "-o",
        page.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let text = std::fs::read_to_string(&page).unwrap();
    assert!(
        !text.contains("http://") && !text.contains("https://") && !text.contains(" src="),
        "the page must need nothing outside it"
    );
    let profile = dir.join("profile");
    let o = Command::new(chromium)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--virtual-time-budget=10000",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg("--dump-dom")
        .arg(format!("file://{}#selftest", page.display()))
        .output()
        .unwrap();
    let dom = String::from_utf8_lossy(&o.stdout);
    assert!(
        dom.contains(&format!("selftest {n} of {n}")),
        "the slider did not reach every step: {}",
        &dom[dom.len().saturating_sub(600)..]
    );
    assert!(
        dom.contains(r#"<pre id="errors"></pre>"#),
        "script errors: {dom}"
    );
}

/// Bad arguments and damaged traces: exit status 2, one line naming the flag, file or line,
/// and no picture left behind.
#[test]
fn bad_traces_and_flags_are_refused() {
    let dir = scratch("bad");
    let trace = traced(&dir);
    let t = trace.to_str().unwrap();
    let text = std::fs::read_to_string(&trace).unwrap();
    let garbled = dir.join("garbled.jsonl");
    let mut lines: Vec<&str> = text.lines().collect();
    lines[3] = "{\"kind\":\"step\",\"trial\":0";
    std::fs::write(&garbled, lines.join("\n")).unwrap();
    let headless = dir.join("headless.jsonl");
    std::fs::write(
        &headless,
        text.lines().skip(1).collect::<Vec<_>>().join("\n"),
    )
    .unwrap();
    let outside = dir.join("outside.jsonl");
    std::fs::write(&outside, text.replacen("\"cell\":", "\"cell\":9999", 1)).unwrap();
    let run = dir.join("run");
    let r = run.to_str().unwrap();
    let out = dir.join("never.png");
    let o = out.to_str().unwrap();
    for (args, names) in [
        (vec!["trace", r, "--trials", "0", "-o", o], "--trials"),
        (vec!["trace", r, "--from", "999999", "-o", o], "--from"),
        (
            vec!["trace", r, "--rules", "caql,nobody", "-o", o],
            "--rules",
        ),
        (
            vec!["render", t, "-o", dir.join("x.bmp").to_str().unwrap()],
            "-o",
        ),
        (vec!["render", t, "--steps", "5..2", "-o", o], "--steps"),
        (vec!["render", t, "--steps", "x", "-o", o], "--steps"),
        (vec!["render", t, "--steps", "0..99", "-o", o], "--steps"),
        (vec!["render", t, "--trial", "7", "-o", o], "--trial"),
        (
            vec!["render", garbled.to_str().unwrap(), "-o", o],
            "garbled.jsonl:4",
        ),
        (
            vec!["render", headless.to_str().unwrap(), "-o", o],
            "headless.jsonl:1",
        ),
        (
            vec!["render", outside.to_str().unwrap(), "-o", o],
            "outside.jsonl",
        ),
        (
            vec!["render", dir.join("none.jsonl").to_str().unwrap(), "-o", o],
            "none.jsonl",
        ),
    ] {
        let (code, _, err) = caql_bin(&args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{args:?}: {err}");
        assert!(err.contains(names), "{args:?}: {err}");
    }
    let left: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains("never") || n.contains("x.bmp") || n.contains(".tmp"))
        .collect();
    assert!(left.is_empty(), "left behind: {left:?}");
}

#[test]
fn a_frozen_evaluation_gives_each_trial_the_same_outcome_in_any_batch() {
    // In turn, the trials of one batch that share a key would see each other's plays; with
    // the history frozen no play enters it, so the trials must not depend on their batch.
    let (g, mut c, t) = small_run(24);
    let stats: Vec<_> = [1, 5, 24]
        .into_iter()
        .map(|batch| {
            c.eval.batch = batch;
            judge(&c, &g, &Team::All(Method::Caql), &t)
        })
        .collect();
    for s in &stats[1..] {
        assert_eq!(s.mean_return, stats[0].mean_return);
        assert_eq!(s.success, stats[0].success);
        assert_eq!(s.first_step_collisions, stats[0].first_step_collisions);
    }
}

/// A render, a plot or any command stopped by Ctrl-C or SIGTERM while it writes ends at once
/// with 128 + the signal's number and one line, and leaves neither its hidden temporary file nor
/// a part of its output.
#[test]
fn a_stopped_render_leaves_no_file() {
    let dir = scratch("render-stopped");
    // A barely trained team fails its trials, so the trial drawn runs the whole horizon and
    // its animation takes seconds to encode.
    let trace = trace_of(&dir, &["learn.transitions=200"], &["--trials", "1"]);
    for (signal, status) in [("INT", 130), ("TERM", 143)] {
        let out = dir.join(format!("a-{signal}.gif"));
        let mut child = Command::new(env!("CARGO_BIN_EXE_caql"))
            .args(["--quiet", "render", trace.to_str().unwrap(), "-o"])
            .arg(&out)
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let hidden = || {
            std::fs::read_dir(&dir)
                .unwrap()
                .flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(&format!(".a-{signal}.gif.")))
                .collect::<Vec<_>>()
        };
        let t = std::time::Instant::now();
        while hidden().is_empty() {
            assert!(
                child.try_wait().unwrap().is_none(),
                "the render ended before it began to write"
            );
            assert!(t.elapsed().as_secs() < 60, "no temporary file after 60 s");
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        let sent = Command::new("sh")
            .args(["-c", &format!("kill -{signal} {}", child.id())])
            .status()
            .unwrap();
        assert!(sent.success());
        let done = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&done.stderr);
        assert_eq!(done.status.code(), Some(status), "{err}");
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        assert!(err.contains("stopped by"), "{err}");
        assert_eq!(hidden(), Vec::<String>::new(), "a temporary file was left");
        assert!(!out.exists(), "a part of the animation was left");
    }
}
