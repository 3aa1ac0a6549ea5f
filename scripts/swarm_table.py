#!/usr/bin/env python3
"""Summarize `cop-sim run --json` outputs as a markdown table (docs/RESULTS.md).

usage: scripts/swarm_table.py [--float EVAL.json] RUN.json...

With --float (a `cop-train eval --json` of the run the model was exported from, same episode
seeds), adds the float model's win rate on the laydown and the int8-minus-float difference.
"""
import json
import sys


def name(laydown):
    """A laydown as both tools print it: a built-in name, or a file's stem."""
    base = laydown.replace("\\", "/").rsplit("/", 1)[-1]
    return base[:-5] if base.endswith(".toml") else base


def main(argv):
    flt = {}
    if argv[:1] == ["--float"]:
        flt = {name(r["laydown"]): r for r in json.load(open(argv[1]))}
        argv = argv[2:]
    print("| laydown | messages | episodes | win rate % [95% CI] | float win % (diff) | return | COP MSE all / seen / tracked | halluc. within / beyond sight per agent step | delivered frames | Agent::step p50 us | episodes/s per core | radio+harness share |")
    print("|---|---|---:|---|---|---|---|---|---:|---:|---:|---:|")
    for f in argv:
        r = json.load(open(f))
        o, c, h, m = r["outcome"], r["cop"], r["hallucinations"], r["messages"]
        radio = r["radio"]
        if r["no_messages"]:
            msg = "off"
        elif radio["loss"] > 0:
            msg = f"{radio['loss'] * 100:.0f}% loss"
        else:
            msg = "on"
        fl = "-"
        if name(r["laydown"]) in flt and msg == "on":
            fw = flt[name(r["laydown"])]["win_rate"] * 100
            fl = f"{fw:.1f} ({o['win_rate'] * 100 - fw:+.1f})"
        p50 = f"{r['timing']['inference']['p50_us']:.1f}"
        print(f"| {r['laydown']} | {msg} | {o['episodes']} | {o['win_rate'] * 100:.1f} [{o['win_rate_lo'] * 100:.1f}, {o['win_rate_hi'] * 100:.1f}] | {fl} | {o['mean_return']:.2f} +- {o['std_return']:.2f} | {c['mse']:.4f} / {c['mse_seen']:.4f} / {c['mse_tracked']:.4f} | {h['within_sight_per_agent_step']:.3f} / {h['beyond_sight_per_agent_step']:.3f} | {m['delivered']} | {p50} | {r['timing']['episodes_per_core_s']:.0f} | {r['timing']['radio_harness_share'] * 100:.1f}% |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
