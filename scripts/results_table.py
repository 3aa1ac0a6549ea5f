#!/usr/bin/env python3
"""Aggregate `cop-train eval --json` files into the markdown tables of docs/RESULTS.md.

usage: scripts/results_table.py LABEL=EVAL.json[,EVAL.json...] [LABEL=...]

One label per method, one JSON per training seed. Per laydown it prints the win rate mean +- std
over seeds (each seed's own win rate in brackets), the pooled 95% Wilson interval over all seeds'
episodes, the return mean +- std over seeds of each seed's mean return, the pooled timeout rate,
and the COP MSE (methods that have one).
"""
import json
import math
import sys


def wilson(k, n, z=1.959963984540054):
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def mean_std(xs):
    m = sum(xs) / len(xs)
    v = sum((x - m) ** 2 for x in xs) / (len(xs) - 1) if len(xs) > 1 else 0.0
    return m, math.sqrt(v)


def main(args):
    if not args:
        print(__doc__, file=sys.stderr)
        return 2
    groups = []
    for a in args:
        label, files = a.split("=", 1)
        runs = [json.load(open(f)) for f in files.split(",") if f]
        groups.append((label, runs))
    laydowns = [r["laydown"] for r in groups[0][1][0]]
    print("| method | seeds | laydown | win rate % (mean +- std over seeds) [per seed] | pooled 95% CI | return (mean +- std over seeds) | timeout % | COP MSE |")
    print("|---|---:|---|---|---|---|---:|---:|")
    for label, runs in groups:
        for lay in laydowns:
            rows = [next(r for r in run if r["laydown"] == lay) for run in runs]
            wins = [r["win_rate"] * 100 for r in rows]
            wm, ws = mean_std(wins)
            k = sum(round(r["win_rate"] * r["episodes"]) for r in rows)
            n = sum(r["episodes"] for r in rows)
            lo, hi = wilson(k, n)
            # `mean_return` since the shared outcome type (issue 16); older JSON says `return_mean`.
            rm, rs = mean_std([r.get("mean_return", r.get("return_mean")) for r in rows])
            to = sum(r["timeout_rate"] * r["episodes"] for r in rows) / n * 100
            mets = [r["metric"] for r in rows if r.get("metric") is not None]
            met = f"{sum(mets) / len(mets):.4f}" if mets else "-"
            per = ", ".join(f"{w:.1f}" for w in wins)
            print(f"| {label} | {len(rows)} | {lay} | {wm:.1f} +- {ws:.1f} [{per}] | [{lo * 100:.1f}, {hi * 100:.1f}] | {rm:.2f} +- {rs:.2f} | {to:.1f} | {met} |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
