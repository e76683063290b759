#!/usr/bin/env python3
"""CorrNet's Tables 5.6 and 5.7 analogues in markdown, from the corr-error JSONs of
scripts/corrnet_tables.sh (default out/corr/)."""
import json
import os
import sys

THESIS = {"complete-400": "9e-6", "visible-2000": "1e-5", "visible-400": "1e-5",
          "single-step": "1e-5", "mixed": "1e-4", "crumpled": "3e-4"}


def load(d, name):
    p = os.path.join(d, name + ".json")
    return json.load(open(p)) if os.path.exists(p) else None


def row(label, r, fam=None, thesis=""):
    if r is None:
        return f"| {label} | not run | | | {thesis} |"
    if fam is not None:
        f = next((f for f in r["families"] if f["family"] == fam), None)
        if f is None:
            return f"| {label} | no pairs | | | {thesis} |"
        return f"| {label} | {f['pairs']} | {f['mse']:.2e} | {f['mean_l2_mm']:.1f} | {thesis} |"
    trained = "" if r.get("trained_points", r["points"]) == r["points"] else f" (net trained at N = {r['trained_points']})"
    q = r["l2_quantiles_mm"]
    return (f"| {label}{trained} | {r['pairs']} | {r['mse']:.2e} (no flow {r['zero_flow_mse']:.2e}) | "
            f"{r['mean_l2_mm']:.1f} (median {q[0]:.1f}, 90 % {q[1]:.1f}) | {thesis} |")


def main():
    d = sys.argv[1] if len(sys.argv) > 1 else "out/corr"
    vis400, comp, vis2000, mixed = (load(d, n) for n in ["visible-400", "complete-400", "visible-2000", "mixed-400"])
    print("Table 5.6 analogue (single-step goals):\n")
    print("| observation | pairs | MSE (m²) | mean L2 (mm) | thesis MSE |")
    print("| --- | ---: | ---: | ---: | ---: |")
    print(row("complete, N = 400 (priv.)", comp, thesis=THESIS["complete-400"]))
    print(row("visible, N = 2000", vis2000, thesis=THESIS["visible-2000"]))
    print(row("visible, N = 400", vis400, thesis=THESIS["visible-400"]))
    print("\nTable 5.7 analogue (visible, N = 400):\n")
    print("| goals | pairs | MSE (m²) | mean L2 (mm) | thesis MSE |")
    print("| --- | ---: | ---: | ---: | ---: |")
    print(row("single-step", vis400, thesis=THESIS["single-step"]))
    print(row("mixed", mixed, thesis=THESIS["mixed"]).replace("(no flow", "(no flow"))
    print(row("crumpled (the mixed set's crumpled half)", mixed, fam="crumpled", thesis=THESIS["crumpled"]))


if __name__ == "__main__":
    main()
