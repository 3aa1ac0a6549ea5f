#!/usr/bin/env python3
# The int8 swarm table of docs/RESULTS.md from swarm/TAG-LAYDOWN-{on,off}.json (swarm.sh):
#   swarm_table.py shipped cf_s1@1750k spread_s1@1000k
import json, sys
lays = ["train", "test1", "test2", "test3", "ood_pair_edges", "ood_roach_center",
        "ood_overlord_adjacent", "ood_overlord_opposite"]
tags = sys.argv[1:]
def run(tag, lay, c):
    return json.load(open(f"swarm/{tag}-{lay}-{c}.json"))
def win(tag, lay, c):
    return 100 * run(tag, lay, c)["outcome"]["win_rate"]
print("| laydown | " + " | ".join(tags) + " |")
print("|---|" + "---|" * len(tags))
for lay in lays:
    print(f"| {lay} | " + " | ".join(f"{win(t, lay, 'on'):.1f} ({win(t, lay, 'off'):.1f})" for t in tags) + " |")
print("| mean of train, test1, test2, test3 | " + " | ".join(
    f"{sum(win(t, l, 'on') for l in lays[:4]) / 4:.1f}" for t in tags) + " |")
def hall(tag):
    h = run(tag, "train", "on")["hallucinations"]
    return f"{h['within_sight_per_agent_step']:.3f} / {h['beyond_sight_per_agent_step']:.3f}"
print("| in-sight / beyond-sight hallucinations per agent step, train | " + " | ".join(hall(t) for t in tags) + " |")
