#!/usr/bin/env python3
"""The paper's message-dropping test for every shipped model, as one markdown table.

usage: scripts/dropping_table.py [MODELS_DIR]      # default: models

Reads MODELS_DIR/<map>/swarm20k/<laydown>-{on,off,loss30}.json where a model has that folder
(20,000 episodes per laydown), else MODELS_DIR/<map>/swarm/ (`cop-sim run --json`, written by
docs/results/ship_map.sh), for the built-in laydowns train, test1, test2, test3, and prints, per
map and laydown, the win rate with messages, with every inbox empty, their difference with its
95% interval (normal approximation of two independent proportions), and under 30% loss.
"""
import json
import math
import os
import sys

LAYDOWNS = ["train", "test1", "test2", "test3"]


def load(path):
    if not os.path.exists(path):
        return None
    o = json.load(open(path))["outcome"]
    return o["win_rate"], o["episodes"]


def pct(r):
    # As scripts/swarm_table.py prints it.
    return "-" if r is None else f"{100.0 * r[0]:.1f}"


def main(argv):
    root = argv[0] if argv else "models"
    maps = sorted(d for d in os.listdir(root) if os.path.isdir(os.path.join(root, d, "swarm")))
    folder = {m: "swarm20k" if os.path.isdir(os.path.join(root, m, "swarm20k")) else "swarm"
              for m in maps}
    print("| map | laydown | episodes | messages on % | off % | on - off [95% CI] | 30% loss % |")
    print("|---|---|---:|---:|---:|---|---:|")
    for m in maps:
        for lay in LAYDOWNS:
            on, off, loss = (load(os.path.join(root, m, folder[m], f"{lay}-{v}.json"))
                             for v in ("on", "off", "loss30"))
            if on is None:
                continue
            diff = "-"
            if off is not None:
                p1, n1 = on
                p2, n2 = off
                d = p1 - p2
                h = 1.96 * math.sqrt(p1 * (1 - p1) / n1 + p2 * (1 - p2) / n2)
                diff = f"{100 * d:+.1f} [{100 * (d - h):+.1f}, {100 * (d + h):+.1f}]"
            print(f"| {m} | {lay} | {on[1]} | {pct(on)} | {pct(off)} | {diff} | {pct(loss)} |")


if __name__ == "__main__":
    main(sys.argv[1:])
