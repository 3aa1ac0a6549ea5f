#!/usr/bin/env python3
"""One `cop-train eval --json` file as the markdown table of models/<map>/eval.md.

usage: scripts/eval_md.py EVAL.json > eval.md

Per laydown: episodes, greedy win rate with its 95% interval, return mean +- std, COP MSE and
the hallucinations within / beyond sight per agent step (COP runs; '-' otherwise).
"""
import json
import os
import sys

rows = json.load(open(sys.argv[1]))
print("| laydown | episodes | greedy win % [95% CI] | return | COP MSE "
      "| halluc. within / beyond sight per agent step |")
print("|---|---:|---|---|---:|---|")
for r in rows:
    name = os.path.basename(r["laydown"]).removesuffix(".toml")
    h = r.get("hallucinations")
    hal = (f"{h['within_sight_per_agent_step']:.3f} / {h['beyond_sight_per_agent_step']:.3f}"
           if h else "-")
    mse = f"{r['metric']:.4f}" if r.get("metric") is not None else "-"
    print(f"| {name} | {r['episodes']} | {100 * r['win_rate']:.2f} "
          f"[{100 * r['win_rate_lo']:.1f}, {100 * r['win_rate_hi']:.1f}] "
          f"| {r['mean_return']:.2f} +- {r['std_return']:.2f} | {mse} | {hal} |")
