#!/usr/bin/env python3
"""Markdown table of the replay-ratio snapshot evaluations (docs/RESULTS.md).

Reads every `eval/NAME@MARK.json` (1,000 greedy train episodes of one weights snapshot, written
by eval_snaps.sh) and the snapshot's counters in `snapshots.csv` (name, env steps, the run's
own clock in seconds at that checkpoint; see collect_snapshots below), and prints one row per
snapshot ordered by run and env steps. Runs are labelled by the `LABELS` table.

    python3 table.py                      # print the table
    python3 table.py --collect PREFIX=NAME...
        # add to snapshots.csv the snapshots PREFIX@MARK/checkpoint/state.json as NAME@MARK,
        # e.g. --collect runs/long/snap/cop_s1=default_s1 runs/upb4/snap/cop_s1=upb4_s1
"""
import csv
import glob
import json
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
LABELS = {
    "default_s1": ("default (1 update/batch)", "seed 1"),
    "upb4_s1": ("4 updates/batch", "seed 1"),
    "upb4_s2": ("4 updates/batch", "seed 2"),
    "upb4_s1_lr2e-4": ("4 updates/batch, lr 0.0002 after 1M", "seed 1"),
    "upb4_s1_lr1e-4": ("4 updates/batch, lr 0.0002 after 1M, 0.0001 after 1.25M", "seed 1"),
    "lrdecay_s1": ("4 updates/batch, lr 0.0005 -> 0.0001 over 2.5M", "seed 1"),
    "tdlambda_s1": ("4 updates/batch, lr 0.0005 -> 0.0001 over 2.5M, TD(lambda) 0.6", "seed 1"),
}


def collect_snapshots(prefix, name):
    """Rows (NAME@MARK, t_env, elapsed_s) from the snapshot dirs PREFIX@MARK/checkpoint/state.json."""
    rows = []
    for snap in sorted(glob.glob(prefix + "@*")):
        mark = snap.rsplit("@", 1)[1]
        state = json.load(open(os.path.join(snap, "checkpoint", "state.json")))
        rows.append((name + "@" + mark, state["t_env"], state["elapsed_s"]))
    return rows


def main():
    path = os.path.join(HERE, "snapshots.csv")
    if len(sys.argv) > 1 and sys.argv[1] == "--collect":
        rows = {}
        if os.path.exists(path):
            for r in csv.DictReader(open(path)):
                rows[r["snapshot"]] = (r["snapshot"], int(r["t_env"]), float(r["elapsed_s"]))
        for spec in sys.argv[2:]:
            prefix, name = spec.rsplit("=", 1)
            for r in collect_snapshots(prefix, name):
                rows[r[0]] = r
        with open(path + ".tmp", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["snapshot", "t_env", "elapsed_s"])
            for r in sorted(rows.values()):
                w.writerow(r)
        os.replace(path + ".tmp", path)
        return
    snaps = {r["snapshot"]: r for r in csv.DictReader(open(path))}
    out = []
    for f in glob.glob(os.path.join(HERE, "eval", "*.json")):
        name = os.path.basename(f)[: -len(".json")]
        if name not in snaps:
            sys.exit(f"{name}: no row in snapshots.csv (run --collect)")
        run = name.split("@")[0]
        ev = json.load(open(f))[0]
        # Older eval JSON (before the shared outcome type) names the interval and mean return
        # `win_lo`, `win_hi`, `return_mean`.
        for new, old in (("win_rate_lo", "win_lo"), ("win_rate_hi", "win_hi"), ("mean_return", "return_mean")):
            ev.setdefault(new, ev.get(old))
        s = snaps[name]
        out.append((list(LABELS).index(run), int(s["t_env"]), run, float(s["elapsed_s"]), ev))
    print("| replay ratio | seed | env steps | wall time (run) | greedy train win % (1000 episodes) [95% CI] | return | COP MSE |")
    print("|---|---|---:|---:|---|---:|---:|")
    for _, t, run, el, ev in sorted(out):
        label, seed = LABELS[run]
        print(
            f"| {label} | {seed} | {t:,} | {el / 60:.0f} min | {100 * ev['win_rate']:.1f} "
            f"[{100 * ev['win_rate_lo']:.1f}, {100 * ev['win_rate_hi']:.1f}] | {ev['mean_return']:.2f} | {ev['metric']:.4f} |"
        )


if __name__ == "__main__":
    main()
