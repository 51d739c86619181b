#!/usr/bin/env python3
"""Learning at scale: CAQL trained at several numbers of environments, then judged by `caql eval`.

    python3 scripts/envs-sweep.py --caql target/release/caql --config configs/mit-follow.toml \
        --envs 512,4096,16384 --seeds 1 --transitions 10000000 --out results/scale/mit-1e7

Trains one run folder per (E, seed) under --out, evaluates each with the paper's protocol and
writes `<out>/envs.json`: per run the train wall time, the CPU seconds it used, and the
evaluation, for every run folder under --out (earlier invocations' too). Run folders that
already hold an evaluation are kept, so a stopped sweep goes on where it stopped. Extra
`--set` pairs go to every training run.
"""
import argparse
import json
import os
import resource
import subprocess
import sys
import time


def cpu_seconds():
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run(cmd):
    done = subprocess.run(cmd, stdout=subprocess.PIPE, text=True)
    if done.returncode != 0:
        sys.exit(f"envs-sweep: {' '.join(cmd)} failed with status {done.returncode}")
    return done.stdout


def numbers(text, flag):
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        sys.exit(f"envs-sweep: {flag} wants comma-separated integers, not {text!r}")
    if not values or min(values) < 1:
        sys.exit(f"envs-sweep: {flag} wants positive integers, not {text!r}")
    return values


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--caql", default="target/release/caql")
    ap.add_argument("--config", required=True)
    ap.add_argument("--envs", required=True)
    ap.add_argument("--seeds", default="1")
    ap.add_argument("--transitions", type=int, required=True)
    ap.add_argument("--backend", default="cpu")
    ap.add_argument("--trials", type=int, default=0, help="evaluation trials (0: the config's)")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    envs, seeds = numbers(a.envs, "--envs"), numbers(a.seeds, "--seeds")
    if a.transitions < 1:
        sys.exit("envs-sweep: --transitions must be positive")
    os.makedirs(a.out, exist_ok=True)
    summary_path = os.path.join(a.out, "envs.json")
    runs = []
    for e in envs:
        for s in seeds:
            folder = os.path.join(a.out, f"e{e}-s{s}")
            record = os.path.join(folder, "sweep.json")
            if os.path.exists(record):
                with open(record) as f:
                    runs.append(json.load(f))
                continue
            sets = [f"learn.envs={e}", f"learn.seed={s}", f"learn.transitions={a.transitions}"]
            cmd = [a.caql, "--quiet", "--backend", a.backend, "train", a.config, "-o", folder]
            for kv in sets + a.set:
                cmd += ["--set", kv]
            cpu0, wall0 = cpu_seconds(), time.monotonic()
            run(cmd)
            wall, cpu = time.monotonic() - wall0, cpu_seconds() - cpu0
            with open(os.path.join(folder, "run.json")) as f:
                info = json.load(f)
            ev = [a.caql, "--quiet", "--backend", a.backend, "eval", folder, "--json"]
            if a.trials:
                ev += ["--set", f"eval.trials={a.trials}"]
            stats = json.loads(run(ev))["stats"]
            entry = {
                "scenario": info["scenario"],
                "envs": e,
                "seed": s,
                "transitions": info["transitions"],
                "train_wall_s": info["wall_s"],
                "train_cpu_s": cpu,
                "process_wall_s": wall,
                "eval": stats,
            }
            with open(record, "w") as f:
                json.dump(entry, f, indent=1)
            runs.append(entry)
            print(f"E={e} seed={s}: return {stats['mean_return']:.3f}, success "
                  f"{100 * stats['success']:.2f}%, train {info['wall_s']:.0f} s", flush=True)
    # Runs of earlier invocations into the same folder stay in the summary.
    named = {(r["envs"], r["seed"]) for r in runs}
    for name in sorted(os.listdir(a.out)):
        record = os.path.join(a.out, name, "sweep.json")
        if os.path.isfile(record):
            with open(record) as f:
                entry = json.load(f)
            if (entry.get("envs"), entry.get("seed")) not in named:
                runs.append(entry)
    runs.sort(key=lambda r: (r["envs"], r["seed"]))
    with open(summary_path, "w") as f:
        json.dump({"command": " ".join(sys.argv), "runs": runs}, f, indent=1)


if __name__ == "__main__":
    main()
