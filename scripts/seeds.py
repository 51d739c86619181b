#!/usr/bin/env python3
"""Table I over seeds: mean and spread of several `caql reproduce` outputs (their table1.json).

    python3 scripts/seeds.py results/crossing results/crossing-s2 results/crossing-s3

Prints one Markdown row per scenario: each method's mean return over the folders (± the
sample standard deviation when there are two or more), CAQL minus No-Coord's own run and ABAP
minus No-Coord's rule on CAQL's theta (mean, then per folder), CAQL's share of QMDP's return and
CAQL's lowest success rate.
"""
import json
import statistics
import sys


def spread(values):
    mean = statistics.mean(values)
    if len(values) < 2:
        return f"{mean:.3f}"
    return f"{mean:.3f} ± {statistics.stdev(values):.3f}"


def signed(values):
    each = ", ".join(f"{v:+.3f}" for v in values)
    return f"{statistics.mean(values):+.3f} ({each})"


def main(folders):
    if not folders:
        sys.exit("usage: seeds.py FOLDER... (each holding a caql reproduce table1.json)")
    runs = []
    for folder in folders:
        path = f"{folder}/table1.json"
        try:
            with open(path) as f:
                runs.append(json.load(f))
        except (OSError, ValueError) as e:
            sys.exit(f"{path}: {e}")
    ids = [s["id"] for s in runs[0]["scenarios"]]
    for run, folder in zip(runs, folders):
        if [s["id"] for s in run["scenarios"]] != ids:
            sys.exit(f"{folder}/table1.json: its scenarios differ from {folders[0]}'s")
    print("| Env. | CAQL | No-Coord | Central | QMDP | CAQL - No-Coord | "
          "ABAP - No-Coord's rule (CAQL's theta) | CAQL / QMDP | CAQL success (lowest) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for i in range(len(ids)):
        sc = [run["scenarios"][i] for run in runs]

        def stats(method):
            return [s["results"][method]["stats"] for s in sc]

        caql = [s["mean_return"] for s in stats("caql")]
        no_coord = [s["mean_return"] for s in stats("no-coord")]
        central = [s["mean_return"] for s in stats("central")]
        qmdp = statistics.mean(s["mean_return"] for s in stats("qmdp"))
        rule = [s["results"]["caql"]["rules_on_this_theta"]["no-coord"]["mean_return"] for s in sc]
        lowest = min(s["success"] for s in stats("caql"))
        print(f"| {sc[0]['label']} | {spread(caql)} | {spread(no_coord)} | {spread(central)} | "
              f"{qmdp:.3f} | {signed([a - b for a, b in zip(caql, no_coord)])} | "
              f"{signed([a - b for a, b in zip(caql, rule)])} | "
              f"{100 * statistics.mean(caql) / qmdp:.1f}% | {100 * lowest:.2f}% |")


if __name__ == "__main__":
    main(sys.argv[1:])
