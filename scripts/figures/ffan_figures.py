#!/usr/bin/env python3
"""FFAN's figures from the eval JSONs of scripts/ffan_gt_suites.sh and scripts/ffan_net_suites.sh.

    python scripts/figures/ffan_figures.py [--ffan out/ffan] [--train models] [--out docs/img]

writes
- fig4_7_alignment.png: thesis Fig. 4.7 analogue, the rigidly aligned particle distance (mm, mean
  and std over the 40 cases) on fold-aligned/easy/medium/hard for FFAN with estimated flow, with
  ground-truth flow in RANSAC, and without alignment;
- fig4_10_flow_error.png: thesis Fig. 4.10 analogue, validation flow error (mm) against the number
  of iterations K, from `clothcorr train flow-error ... --json` (if present);
and prints the numbers it plotted. Needs numpy and matplotlib (`pip install numpy matplotlib`).
"""

import argparse
import json
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

SUITES = ["fold-aligned", "fold-easy", "fold-medium", "fold-hard"]
SERIES = [
    ("net", "FFAN, estimated flow + RANSAC"),
    ("net_pass2aligned", "FFAN, estimated flow + RANSAC, aligned-goal nets after alignment"),
    ("net_pass2aligned_snap50", "the same, small alignments (≤ 50 mm) skipped"),
    ("net_pass2aligned_snap50_bank", "the same, picks and places from the pick bank"),
    ("gt", "FFAN, ground-truth flow + RANSAC"),
    ("net_noalign", "FFAN, estimated flow, no alignment"),
    ("gt_noalign", "FFAN, ground-truth flow, no alignment"),
]


def summary(path, metric):
    with open(path) as f:
        m = json.load(f)["summary"][metric]
    return m["mean"], m["std"]


def alignment_figure(ffan, out):
    fig, ax = plt.subplots(figsize=(8, 4.2), dpi=120)
    width = 0.8 / len(SERIES)
    drawn = 0
    for k, (key, label) in enumerate(SERIES):
        means, stds, xs = [], [], []
        for i, s in enumerate(SUITES):
            path = os.path.join(ffan, f"eval_{s}_{key}.json")
            if not os.path.exists(path):
                continue
            m, sd = summary(path, "particle_distance_aligned_mm")
            means.append(m)
            stds.append(sd)
            xs.append(i + (k - (len(SERIES) - 1) / 2) * width)
            print(f"{s:13s} {label:42s} {m:7.2f} ± {sd:6.2f} mm")
        if xs:
            ax.bar(xs, means, width, yerr=stds, capsize=3, label=label)
            drawn += 1
    if drawn == 0:
        raise SystemExit(f"no eval JSONs in {ffan}: run scripts/ffan_gt_suites.sh and scripts/ffan_net_suites.sh")
    ax.set_xticks(range(len(SUITES)))
    ax.set_xticklabels(["aligned", "easy (±5°)", "medium (±45°)", "hard (0–360°)"])
    ax.set_ylabel("aligned particle distance (mm)")
    ax.set_title("Unaligned goals (thesis Fig. 4.7 analogue), 40 cases per suite")
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    path = os.path.join(out, "fig4_7_alignment.png")
    fig.savefig(path + ".tmp.png")
    os.replace(path + ".tmp.png", path)
    print("wrote", path)


def flow_error_figure(path_json, out):
    if not os.path.exists(path_json):
        print("no", path_json, "(run clothcorr train flow-error ... --json it); skipped Fig. 4.10")
        return
    with open(path_json) as f:
        rows = json.load(f)["rows"]
    ks = [r["k"] for r in rows]
    errs = [r["mean_mm"] for r in rows]
    fig, ax = plt.subplots(figsize=(5, 3.5), dpi=120)
    ax.plot(ks, errs, "o-")
    ax.set_xticks(ks)
    ax.set_xlabel("iterations K")
    ax.set_ylabel("flow error (mm, validation)")
    ax.set_title("Iterative correspondences (thesis Fig. 4.10 analogue)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = os.path.join(out, "fig4_10_flow_error.png")
    fig.savefig(path + ".tmp.png")
    os.replace(path + ".tmp.png", path)
    for k, e in zip(ks, errs):
        print(f"K={k}: {e:.2f} mm")
    print("wrote", path)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ffan", default="out/ffan")
    ap.add_argument("--flow-error", default="out/ffan/flow_error.json")
    ap.add_argument("--out", default="docs/img")
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    alignment_figure(a.ffan, a.out)
    flow_error_figure(a.flow_error, a.out)


if __name__ == "__main__":
    main()
