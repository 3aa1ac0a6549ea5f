#!/usr/bin/env python3
# The snapshot table of docs/RESULTS.md ("Keeping the picture") from eval/RUN@MARK.json
# (cop-train eval --json, 1,000 episodes per laydown):
#   eval_table.py eval/drop_s1@250k.json eval/h20_s1@250k.json ...
import json, os, sys
cols = ["train", "test1", "test2", "test3", "ood_pair_edges", "ood_roach_center",
        "ood_overlord_adjacent", "ood_overlord_opposite"]
print("| run @ env steps | " + " | ".join(cols) + " | test3 / train |")
print("|---|" + "---:|" * (len(cols) + 1))
for f in sys.argv[1:]:
    rows = {os.path.basename(r["laydown"]).replace(".toml", ""): r for r in json.load(open(f))}
    w = {c: 100 * rows[c]["win_rate"] for c in cols if c in rows}
    cells = [f"{w[c]:.1f}" if c in w else "-" for c in cols]
    ratio = f"{w['test3'] / w['train']:.2f}" if w.get("train") else "-"
    print(f"| {os.path.basename(f)[:-5]} | " + " | ".join(cells) + f" | {ratio} |")
