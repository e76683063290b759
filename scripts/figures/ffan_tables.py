#!/usr/bin/env python3
"""The README's FFAN tables (Table 4.1, Fig. 4.7 rows, Table 4.2) from the eval JSONs of
scripts/ffan_gt_suites.sh and scripts/ffan_net_suites.sh: `python scripts/figures/ffan_tables.py
[out/ffan]`. Standard library only."""

import json
import os
import sys

R = sys.argv[1] if len(sys.argv) > 1 else "out/ffan"


def m(suite, key, metric):
    path = os.path.join(R, f"eval_{suite}_{key}.json")
    if not os.path.exists(path):
        return None
    return json.load(open(path))["summary"][metric]


def ms(suite, key, metric="particle_distance_mm"):
    v = m(suite, key, metric)
    return "not run" if v is None else f"{v['mean']:.2f} ± {v['std']:.2f}"


print("Table 4.1 analogue, fold-aligned, particle distance mm (mean ± std, 40 cases):\n")
print("| policy | ours | thesis |")
print("| --- | --- | --- |")
print(f"| `ffan` (estimated flow, K = 1, RANSAC, pick nets) | {ms('fold-aligned', 'net')} | FFAN 5.54 ± 1.71 |")
print(f"| `ffan:pass2=aligned` (the aligned-goal nets after alignment) | {ms('fold-aligned', 'net_pass2aligned')} | |")
print(f"| `ffan:pass2=aligned,snap=50` (the same, goals RANSAC would move by at most 50 mm kept in place) | {ms('fold-aligned', 'net_pass2aligned_snap50')} | |")
print(f"| `ffan:pass2=aligned,snap=50,second-pick=flow` (the same, a second arm at the longest flow) | {ms('fold-aligned', 'net_pass2aligned_snap50_flowsecond')} | |")
print(f"| `ffan:pass2=aligned,snap=50,look=3` (privileged: the nets' candidates tried in the simulator) | {ms('fold-aligned', 'net_pass2aligned_snap50_look3')} | |")
print(f"| `ffan:pass2=aligned,snap=50,sym=mesh,pick-sym=grid` (the same, both nets averaged over the towel's symmetries) | {ms('fold-aligned', 'net_pass2aligned_snap50_tta')} | |")
print(f"| `ffan:pass2=aligned,snap=50,picks=bank` (the same, picks and places from the nearest training examples) | {ms('fold-aligned', 'net_pass2aligned_snap50_bank')} | |")
print(f"| `ffan:picks=bank` (the default pipeline, picks and places from the pick bank) | {ms('fold-aligned', 'net_bank')} | |")
print(f"| `ffan:picks=rule` (estimated flow, flow rule picks) | {ms('fold-aligned', 'net_rule')} | |")
print(f"| `ffan --flow gt` (ground-truth flow, pick nets) | {ms('fold-aligned', 'gt')} | |")
print(f"| `ffan:look=3 --flow gt` (privileged: ground-truth flow, the nets' candidates tried in the simulator) | {ms('fold-aligned', 'gt_look3')} | |")
print(f"| `ffan:picks=rule --flow gt` (ground-truth flow, flow rule) | {ms('fold-aligned', 'gt_rule')} | |")
print(f"| `ffan:picks=bank --flow gt` (ground-truth flow, the pick bank) | {ms('fold-aligned', 'gt_bank')} | |")
print(f"| `oracle-flow` | {ms('fold-aligned', 'oracle')} | FFN 4.26 ± 2.62 |")
print(f"| `random` | {ms('fold-aligned', 'random')} | |")
print("\nFig. 4.7 analogue, aligned particle distance mm:\n")
cols = [("net", "estimated flow + RANSAC"), ("net_pass2aligned", "estimated flow + RANSAC, pass2=aligned"), ("net_pass2aligned_snap50", "the same, snap=50"), ("net_pass2aligned_snap50_bank", "the same, picks=bank"), ("net_bank", "estimated flow + RANSAC, picks=bank"), ("gt", "GT flow + RANSAC"), ("net_noalign", "estimated flow, no alignment"),
        ("gt_noalign", "GT flow, no alignment"), ("gt_rule", "GT flow + RANSAC, rule picks"), ("oracle", "oracle-flow"), ("random", "random")]
print("| suite | " + " | ".join(c[1] for c in cols) + " |")
print("| --- |" + " --- |" * len(cols))
for s in ["fold-aligned", "fold-easy", "fold-medium", "fold-hard"]:
    print(f"| {s} | " + " | ".join(ms(s, c, "particle_distance_aligned_mm") for c, _ in cols) + " |")
print("\nThe pick bank's turn search (bank-turn=on), aligned / aligned up to symmetry, mm:\n")
for key, label in [("net_bank_turn", "`ffan:picks=bank,bank-turn=on`"), ("gt_bank_turn", "`ffan:flow=gt,picks=bank,bank-turn=on`")]:
    print(f"- {label}: " + ", ".join(f"{s} {ms(s, key, 'particle_distance_aligned_mm')} / {ms(s, key, 'particle_distance_aligned_sym_mm')}" for s in ["fold-aligned", "fold-hard"]))
print("\nTable 4.2 analogue, estimated flow with (K = 3) and without (K = 1) iterative correspondences:\n")
print("| suite (metric) | K = 3 | K = 1 |")
print("| --- | --- | --- |")
print(f"| fold-aligned (particle distance) | {ms('fold-aligned', 'net_k3')} | {ms('fold-aligned', 'net')} |")
print(f"| fold-hard (aligned distance) | {ms('fold-hard', 'net_k3', 'particle_distance_aligned_mm')} | {ms('fold-hard', 'net', 'particle_distance_aligned_mm')} |")
print(f"\nfold-val (validation, 200 cases): `ffan` {ms('fold-val', 'net')}, `ffan:pass2=aligned` {ms('fold-val', 'net_pass2aligned')}, `ffan:pass2=aligned,snap=50` {ms('fold-val', 'net_pass2aligned_snap50')}, `second-pick=flow` {ms('fold-val', 'net_pass2aligned_snap50_flowsecond')}, `look=3` {ms('fold-val', 'net_pass2aligned_snap50_look3')}, `sym=mesh,pick-sym=grid` {ms('fold-val', 'net_pass2aligned_snap50_tta')}, `picks=bank` {ms('fold-val', 'net_pass2aligned_snap50_bank')}")
print("\nInference, policy_ms per action (mean), fold-aligned:")
for key in ["net", "net_pass2aligned", "net_pass2aligned_snap50", "net_pass2aligned_snap50_flowsecond", "net_pass2aligned_snap50_look3", "net_pass2aligned_snap50_tta", "net_pass2aligned_snap50_bank", "net_bank", "net_k3", "net_noalign", "gt", "gt_look3", "gt_rule"]:
    v = m("fold-aligned", key, "policy_ms")
    if v is not None:
        print(f"- {key}: {v['mean']:.1f} ms")
