#!/usr/bin/env python3
"""How an eval's picks compare with the goal's own actions: per group (the goal's arm count ×
the arms the policy used) the cases, the median distance of the policy's picks to the nearest
true pick, and the mean particle distance; then per kind of goal (its arms, and where each
picked: `corner` = within 2 particles of a corner in both directions, `edge` = on the border,
`inner` = elsewhere; the generator draws 60 / 30 / 10 %) the cases and the mean particle
distance. `python3 scripts/figures/ffan_pick_stats.py SUITE EVAL.json [EVAL.json ...]` (SUITE: a
cached suite under data/suites/, e.g. fold-val; the flat 48 x 48 towel of spacing 6.25 mm).
Standard library only."""

import json
import math
import statistics
import sys

suite, files = sys.argv[1], sys.argv[2:]
index = json.load(open(f"data/suites/{suite}/index.json"))
truth = {c["id"]: c["goal_actions"][0]["arms"] for c in index["cases"]}
HALF, SPACING = 0.146875, 0.00625  # the flat towel's half side and particle spacing, m


def kind(pick):
    """Where a pick on the flat, centred towel lies: corner, edge or inner."""
    ax, ay = abs(pick[0]), abs(pick[1])
    if min(ax, ay) >= HALF - 2 * SPACING - 1e-4:
        return "corner"
    if max(ax, ay) >= HALF - 1e-4:
        return "edge"
    return "inner"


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
    kinds = {}
    for c in cases:
        arms = truth[c["id"]]
        key = f"{len(arms)} arm(s), " + " + ".join(sorted(kind(a["pick"]) for a in arms))
        kinds.setdefault(key, []).append(c["particle_distance_mm"])
    for key, dists in sorted(kinds.items()):
        print(f"  goal {key:24s} {len(dists):3d} cases, particle distance {statistics.fmean(dists):.2f} mm")
