#!/usr/bin/env python3
"""How an eval's picks compare with the goal's own actions: per group (the goal's arm count ×
the arms the policy used) the cases, the median distance of the policy's picks to the nearest
true pick, and the mean particle distance. `python3 scripts/figures/ffan_pick_stats.py SUITE
EVAL.json [EVAL.json ...]` (SUITE: a cached suite under data/suites/, e.g. fold-val). Standard
library only."""

import json
import math
import statistics
import sys

suite, files = sys.argv[1], sys.argv[2:]
index = json.load(open(f"data/suites/{suite}/index.json"))
truth = {c["id"]: c["goal_actions"][0]["arms"] for c in index["cases"]}
for path in files:
    cases = json.load(open(path))["cases"]
    groups = {}
    for c in cases:
        true_arms = truth[c["id"]]
        arms = c["action_list"][0]["arms"] if c["action_list"] else []
        off = [min(math.dist(a["pick"][:2], t["pick"][:2]) for t in true_arms) * 1e3 for a in arms]
        key = (len(true_arms), len(arms))
        groups.setdefault(key, []).append((max(off) if off else float("inf"), c["particle_distance_mm"]))
    print(path)
    for (t, a), rows in sorted(groups.items()):
        print(
            f"  goal {t} arm(s), policy {a}: {len(rows):3d} cases, picks off a median "
            f"{statistics.median(r[0] for r in rows):.1f} mm, particle distance "
            f"{statistics.fmean(r[1] for r in rows):.2f} mm"
        )
