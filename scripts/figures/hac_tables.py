#!/usr/bin/env python3
"""HAC-Cloth's Tables 5.1, 5.2, 5.4, 5.5, 5.3 and the Fig. 5.7 numbers in markdown, from the eval
JSONs of scripts/hac_tables.sh (default out/hac/)."""
import json
import os
import sys

D = sys.argv[1] if len(sys.argv) > 1 else "out/hac"


def load(name):
    p = os.path.join(D, name + ".json")
    return json.load(open(p)) if os.path.exists(p) else None


def mm(r, key="particle_distance_mm"):
    if r is None:
        return "not run"
    s = r["summary"][key]
    return f"{s['mean']:.2f} ± {s['std']:.2f}"


def ni(r):
    if r is None:
        return "not run"
    s = r["summary"]["ni"]
    return f"{s['mean']:.3f} ± {s['std']:.3f}"


def episode_s(r):
    if r is None:
        return "not run"
    cases = r["cases"]
    t = [(c["policy_ms"] + c["sim_ms"]) / 1e3 for c in cases]
    return f"{sum(t) / len(t):.2f}"


print("Table 5.1 analogue (`fold-aligned`, horizon 5):\n")
print("| input | ours, mm | thesis, mm |\n| --- | ---: | ---: |")
print(f"| `gt` | {mm(load('fold-aligned_gt_h5'))} | 5.87 |")
print("\nTable 5.2 analogue (`fold-multistep`, horizon 5, no subgoals):\n")
print("| input | ours, mm | thesis, mm |\n| --- | ---: | ---: |")
print(f"| `gt` | {mm(load('fold-multistep_gt_h5'))} | 25.74 |")
print("\nTable 5.4 analogue (folding by input; single-step = `fold-aligned` at horizon 1, "
      "multi-step = `fold-multistep` at 5; `fold-canonical` at 5 beside them):\n")
print("| input | single-step, mm | multi-step, mm | `fold-canonical`, mm | thesis single / multi |")
print("| --- | ---: | ---: | ---: | ---: |")
for inp, th in [("gt", "7 / 28"), ("goal_points", "33 / 50"), ("estimated", "45 / 58")]:
    print(f"| `{inp.replace('_', '-')}` | {mm(load(f'fold-aligned_{inp}_h1'))} | "
          f"{mm(load(f'fold-multistep_{inp}_h5'))} | {mm(load(f'fold-canonical_{inp}_h5'))} | {th} |")
print("\nFig. 5.7 analogue (NI, mean ± std over the suite's 20 cases):\n")
print("| input | suite | horizon 5 | horizon 10 |\n| --- | --- | ---: | ---: |")
for inp in ["gt", "estimated", "goal_points", "none"]:
    for suite in ["smooth-crumpled", "smooth-flipped", "smooth-align"]:
        a, b = load(f"{suite}_{inp}_h5"), load(f"{suite}_{inp}_h10")
        if a is None and b is None:
            continue
        print(f"| `{inp.replace('_', '-')}` | `{suite}` | {ni(a)} | {ni(b)} |")
print("\nTable 5.5 analogue (`smooth-align`, NI at horizon 5 / 10):\n")
print("| input | ours | thesis |\n| --- | ---: | ---: |")
for inp, th in [("gt", "0.952"), ("goal_points", "0.902"), ("estimated", "0.776"), ("none", "0.899")]:
    a, b = load(f"smooth-align_{inp}_h5"), load(f"smooth-align_{inp}_h10")
    print(f"| `{inp.replace('_', '-')}` | {ni(a)} / {ni(b)} | {th} |")
print("\nTable 5.3 analogue (seconds per smoothing episode, policy + simulation, horizon 10, "
      "`smooth-crumpled`):\n")
print("| input | ours, s | thesis, s (GPU) |\n| --- | ---: | ---: |")
for inp in ["gt", "none"]:
    print(f"| `{inp}` | {episode_s(load(f'smooth-crumpled_{inp}_h10'))} | 4.01 |")
