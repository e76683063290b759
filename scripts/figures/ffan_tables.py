#!/usr/bin/env python3
"""FFAN's results tables (thesis Table 4.1, Fig. 4.7, Table 4.2 and Fig. 4.10 analogues, the
validation suites, `fold-canonical` beside `fold-aligned`) as Markdown, from the eval JSONs that
scripts/ffan_gt_suites.sh, scripts/ffan_net_suites.sh and scripts/ffan_canonical.sh write under
out/ffan/.

    python3 scripts/figures/ffan_tables.py [DIR]                      # print the tables
    python3 scripts/figures/ffan_tables.py [DIR] --write docs/results.md
    python3 scripts/figures/ffan_tables.py [DIR] --section canonical --write docs/results.md
    python3 scripts/figures/ffan_tables.py [DIR] --timings            # policy_ms per action too

DIR defaults to out/ffan. Two sections: `main` (the thesis analogues and the validation suites)
and `canonical` (`fold-canonical` beside `fold-aligned`, per fold family, with the nearest
training goals that scripts/ffan_canonical.sh measures); `--section` picks one (default: both).
`--write FILE` replaces, for each section made, the part of FILE between the lines
`<!-- ffan_tables:begin -->` and `<!-- ffan_tables:end -->` (`ffan_tables:canonical:begin` /
`...:end` for the canonical section), written atomically, and leaves the rest alone. Each row's policy label, preset and privileged column come from the `policy` field of
its JSON (the name `clothcorr eval` recorded); a file that is not there is "not run", a metric a
file lacks is "—". Fig. 4.10 is read from DIR/flow_error.json (`clothcorr train flow-error ...
--json out/ffan/flow_error.json`). Standard library only."""

import argparse
import json
import os
import re
import sys

MARKERS = {
    "main": ("<!-- ffan_tables:begin -->", "<!-- ffan_tables:end -->"),
    "canonical": ("<!-- ffan_tables:canonical:begin -->", "<!-- ffan_tables:canonical:end -->"),
}

# `--policy` presets and the compact labels they stand for.
PRESETS = {
    "ffan": "ffan",
    "ffan-best": "ffan:pass2=aligned,snap=50,picks=bank",
    "ffan-turn": "ffan:picks=bank,bank-turn=on",
    "ffan-thesis": "ffan:iters=3",
    "ffan-gt": "ffan:flow=gt",
}

# Each row: the JSON's key (eval_SUITE_KEY.json), the compact label the scripts run (shown when
# the file is missing), and what the policy does.
ROWS = {
    "net": ("ffan", "3DFlowNet flow (K = 1), RANSAC alignment, 3DPickNet1/2 (the default FFAN)"),
    "net_noalign": ("ffan:align=off", "the default without RANSAC alignment"),
    "net_k3": ("ffan:iters=3", "the default with the thesis' K = 3 flow iterations"),
    "net_rule": ("ffan:picks=rule", "the default's flow, flow-rule picks instead of the pick nets"),
    "net_pass2aligned": ("ffan:pass2=aligned", "aligned-goal flow and pick nets after alignment"),
    "net_pass2aligned_snap50": ("ffan:pass2=aligned,snap=50", "the same, a goal RANSAC would move by ≤ 50 mm left in place"),
    "net_pass2aligned_snap50_flowsecond": ("ffan:pass2=aligned,snap=50,second-pick=flow", "the same, a second arm at the longest flow a third of the towel away"),
    "net_pass2aligned_snap50_look3": ("ffan:pass2=aligned,snap=50,look=3", "the same, the pick nets' candidates simulated, the nearest to the estimated goal taken"),
    "net_pass2aligned_snap50_tta": ("ffan:pass2=aligned,snap=50,sym=mesh,pick-sym=grid", "the same, flow and pick nets averaged over the towel's symmetries"),
    "net_pass2aligned_snap50_bank": ("ffan:pass2=aligned,snap=50,picks=bank", "the same flow, picks and places from the pick bank (retrieval)"),
    "net_pass2aligned_snap50_bank_rigid": ("ffan:pass2=aligned,snap=50,picks=bank,bank-fit=rigid", "the same, each example's shape judged after a planar ICP"),
    "net_pass2aligned_snap50_bank_turn": ("ffan:pass2=aligned,snap=50,picks=bank,bank-turn=on", "the same, the bank tries every turn of every example"),
    "net_bank": ("ffan:picks=bank", "the default's flow, picks and places from the pick bank (retrieval)"),
    "net_bank_turn": ("ffan:picks=bank,bank-turn=on", "the same, the bank tries every turn of every example"),
    "gt": ("ffan:flow=gt", "ground-truth flow, RANSAC, 3DPickNet1/2"),
    "gt_noalign": ("ffan:flow=gt,align=off", "ground-truth flow, no alignment, 3DPickNet1/2"),
    "gt_rule": ("ffan:flow=gt,picks=rule", "ground-truth flow, RANSAC, flow-rule picks"),
    "gt_look3": ("ffan:flow=gt,look=3", "ground-truth flow, the pick nets' candidates simulated"),
    "gt_bank": ("ffan:flow=gt,picks=bank", "ground-truth flow, RANSAC, the pick bank (retrieval)"),
    "gt_noalign_bank": ("ffan:flow=gt,align=off,picks=bank", "ground-truth flow, no alignment, the pick bank (retrieval)"),
    "gt_bank_turn": ("ffan:flow=gt,picks=bank,bank-turn=on", "ground-truth flow, the bank's turn search"),
    "oracle": ("oracle-flow", "picks by the flow rule on the ground-truth flow, place = pick + flow"),
    "replay": ("oracle-replay", "replays the actions that made the goal"),
    "random": ("random", "a random particle placed at a random point: the floor"),
}

FOLD_SUITES = ["fold-aligned", "fold-easy", "fold-medium", "fold-hard"]
PD, AL, SYM = "particle_distance_mm", "particle_distance_aligned_mm", "particle_distance_aligned_sym_mm"


def parse(name):
    """`ffan:a=b,c=d` (or a preset) → ("ffan", {"a": "b", "c": "d"}); other names → (name, {})."""
    name = PRESETS.get(name, name)
    base, _, rest = name.partition(":")
    opts = dict(item.split("=", 1) for item in rest.split(",") if "=" in item)
    return base, opts


def preset(name):
    """The preset a policy name is, or ""."""
    if name in PRESETS or name in ("oracle-flow", "oracle-replay", "random"):
        return name
    for p, label in PRESETS.items():
        if parse(label) == parse(name):
            return p
    return ""


def privileged(name):
    """What privileged information the policy `name` uses, derived from the name alone."""
    base, opts = parse(name)
    if base == "ffan":
        gt = opts.get("flow") == "gt"
        look = opts.get("look", "off") != "off"
        # The mesh graph goes into 3DFlowNet, the pick nets, the bank's labelling, refine=parts
        # and the symmetries; ground-truth flow with flow-rule picks needs none of them.
        rule_only = gt and opts.get("picks") == "rule" and not look and not any(
            opts.get(k, "off") != "off" for k in ("sym", "pick-sym", "refine"))
        what = ["state"] + ([] if rule_only else ["mesh"])
        what += ["GT flow"] if gt else []
        what += ["sim lookahead"] if look else []
        return ", ".join(what)
    return {"oracle-flow": "state, GT flow", "oracle-replay": "goal's actions", "random": "state"}.get(base, "?")


class Results:
    def __init__(self, root):
        self.root = root

    def load(self, suite, key):
        path = os.path.join(self.root, f"eval_{suite}_{key}.json")
        if not os.path.exists(path):
            return None
        with open(path) as f:
            return json.load(f)

    def cell(self, suite, key, metric):
        d = self.load(suite, key)
        if d is None:
            return "not run"
        v = d.get("summary", {}).get(metric)
        if not v or v.get("mean") is None:
            return "—"
        if v.get("std") is None:
            return f"{v['mean']:.2f}"
        return f"{v['mean']:.2f} ± {v['std']:.2f}"

    def mean(self, suite, key, metric):
        d = self.load(suite, key)
        v = d and d.get("summary", {}).get(metric)
        return v["mean"] if v and v.get("mean") is not None else None

    def policy(self, key, suites):
        """The policy name recorded in the first of `suites` that has a JSON for `key`."""
        for s in suites:
            d = self.load(s, key)
            if d and d.get("policy"):
                return d["policy"]
        return ROWS[key][0]

    def label(self, key, suites):
        name = self.policy(key, suites)
        return f"`{name}`", f"`{preset(name)}`" if preset(name) else "", privileged(name)


def table(head, rows):
    out = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


def ratio(r, key, a, b):
    x, y = r.mean(a[0], key, a[1]), r.mean(b[0], key, b[1])
    return f"{x / y:.2f}×" if x is not None and y else ""


def markdown(r, timings=False):
    out = []
    say = out.append

    say("### Table 4.1 analogue: `fold-aligned` (test), particle distance\n")
    say("40 cases, horizon 1, mm, mean ± std.\n")
    t41 = [
        ("net", "FFAN 5.54 ± 1.71 (K = 3, no alignment)"), ("net_pass2aligned", ""), ("net_pass2aligned_snap50", ""),
        ("net_pass2aligned_snap50_flowsecond", ""), ("net_pass2aligned_snap50_look3", ""),
        ("net_pass2aligned_snap50_tta", ""), ("net_pass2aligned_snap50_bank", ""), ("net_bank", ""),
        ("net_bank_turn", ""), ("net_rule", ""), ("gt", ""), ("gt_look3", ""), ("gt_rule", ""), ("gt_bank", ""),
        ("gt_noalign_bank", ""), ("oracle", "HAC-Cloth, GT flow, horizon 5: 5.87 (Table 5.1)"), ("replay", ""), ("random", ""),
    ]
    rows = []
    for key, thesis in t41:
        lab, pre, priv = r.label(key, ["fold-aligned"])
        rows.append([lab, pre, ROWS[key][1], priv, r.cell("fold-aligned", key, PD), thesis])
    say(table(["policy", "preset", "what it does", "privileged", "ours, mm", "thesis (FleX)"], rows))
    say("\nThesis reference method: FabricFlowNet (FFN, depth images) 4.26 ± 2.62 mm on its aligned test set.\n")

    say("### Fig. 4.7 analogue: the four folding test suites, aligned particle distance\n")
    say("![FFAN on rotated goals](img/fig4_7_alignment.png)\n")
    say("40 cases per suite, horizon 1, mm (the distance after the best turn about z and shift in xy). "
        "The thesis gives this figure as a plot only: there, FFAN with estimated correspondences beats FFN on "
        "medium and hard, and with ground-truth correspondences in RANSAC it beats FFN on all four.\n")
    f47 = ["net", "net_pass2aligned", "net_pass2aligned_snap50", "net_pass2aligned_snap50_bank", "net_bank",
           "net_noalign", "gt", "gt_noalign", "gt_rule", "oracle", "random"]
    rows = []
    for key in f47:
        lab, pre, priv = r.label(key, FOLD_SUITES)
        rows.append([lab, pre, priv] + [r.cell(s, key, AL) for s in FOLD_SUITES]
                    + [ratio(r, key, ("fold-hard", AL), ("fold-aligned", AL))])
    say(table(["policy", "preset", "privileged", "fold-aligned", "fold-easy (±5°)", "fold-medium (±45°)",
               "fold-hard (0–360°)", "hard / aligned"], rows))

    say("\n### Up to the towel's symmetry: `fold-aligned` and `fold-hard`\n")
    say("Aligned distance, and the same minimised over the towel's 8 grid relabellings "
        "(`particle_distance_aligned_sym_mm`), mm.\n")
    sym_rows = ["net", "net_k3", "net_pass2aligned_snap50_bank", "net_bank_turn", "gt_noalign", "gt_bank_turn"]
    rows = []
    for key in sym_rows:
        lab, pre, priv = r.label(key, ["fold-aligned", "fold-hard"])
        rows.append([lab, pre, priv, r.cell("fold-aligned", key, AL), r.cell("fold-aligned", key, SYM),
                     r.cell("fold-hard", key, AL), r.cell("fold-hard", key, SYM)])
    say(table(["policy", "preset", "privileged", "fold-aligned aligned", "fold-aligned up to symmetry",
               "fold-hard aligned", "fold-hard up to symmetry"], rows))

    say("\n### Table 4.2 analogue: iterative correspondences (K = 3) against one pass (K = 1)\n")
    say("Estimated flow (`ffan:iters=3` against `ffan`), 40 cases, mm.\n")
    say(table(["suite (metric)", "K = 3", "K = 1", "thesis K = 3", "thesis K = 1"], [
        ["fold-aligned (particle distance)", r.cell("fold-aligned", "net_k3", PD), r.cell("fold-aligned", "net", PD),
         "5.54", "10.59"],
        ["fold-hard (aligned distance)", r.cell("fold-hard", "net_k3", AL), r.cell("fold-hard", "net", AL), "", ""],
    ]))

    say("\n### Fig. 4.10 analogue: flow error against K\n")
    fe = os.path.join(r.root, "flow_error.json")
    if os.path.exists(fe):
        with open(fe) as f:
            d = json.load(f)
        rows = d["rows"]
        say("![flow error against K](img/fig4_10_flow_error.png)\n")
        say("3DFlowNet's mean end-point error on validation samples of its training data, moved by K passes "
            "(`clothcorr train flow-error --data data/ffan-fold-1024 --weights models/flownet.safetensors "
            "--ks 1,2,3,4 --json out/ffan/flow_error.json`). The thesis' curve (a plot only) is lowest at K = 3.\n")
        say(table(["K"] + [str(x["k"]) for x in rows], [["flow error, mm"] + [f"{x['mean_mm']:.2f}" for x in rows]]))
    else:
        say(f"not run (no {fe}: `clothcorr train flow-error ... --json {fe}`)")

    say("\n### Validation suites\n")
    say("`fold-val`: 200 goals made like `fold-aligned`'s from another seed, particle distance, mm.\n")
    val = ["net", "net_pass2aligned", "net_pass2aligned_snap50", "net_pass2aligned_snap50_flowsecond",
           "net_pass2aligned_snap50_look3", "net_pass2aligned_snap50_tta", "net_pass2aligned_snap50_bank"]
    rows = []
    for key in val:
        lab, pre, priv = r.label(key, ["fold-val"])
        rows.append([lab, pre, priv, r.cell("fold-val", key, PD)])
    say(table(["policy", "preset", "privileged", "fold-val"], rows))
    say("\n`fold-val-medium`: `fold-val`'s goals turned by U(−45, 45)°, 200 cases, aligned distance, mm.\n")
    rows = []
    for key in ["net", "net_pass2aligned_snap50", "net_pass2aligned_snap50_bank", "net_pass2aligned_snap50_bank_rigid"]:
        lab, pre, priv = r.label(key, ["fold-val-medium"])
        rows.append([lab, pre, priv, r.cell("fold-val-medium", key, AL)])
    say(table(["policy", "preset", "privileged", "fold-val-medium"], rows))
    say("\n`fold-val-hard`: `fold-val`'s goals turned by U(0, 360)°, its first 40 cases (`--cases 40`), mm.\n")
    rows = []
    for key in ["net", "net_bank_turn", "net_pass2aligned_snap50_bank_turn"]:
        lab, pre, priv = r.label(key, ["fold-val-hard"])
        rows.append([lab, pre, priv, r.cell("fold-val-hard", key, AL), r.cell("fold-val-hard", key, SYM)])
    say(table(["policy", "preset", "privileged", "aligned", "aligned up to symmetry"], rows))

    say("\nprivileged: *state* = the simulator's positions of every particle (hidden ones included) of the "
        "observation and the goal, which FFAN uses as its point clouds; *mesh* = the simulator's mesh graph, "
        "which the networks run on; *GT flow* = the ground-truth flow goal − observation per particle; "
        "*sim lookahead* = candidate actions simulated from the true state; *goal's actions* = the actions "
        "that made the goal. The pick bank (`picks=bank`) is a retrieval component: it looks the picks and "
        "places up among 8192 training folds.")

    if timings:
        say("\n### Inference per action, `fold-aligned`\n")
        say("Mean `policy_ms` of each JSON: load-dependent, compare only within one run of the scripts.\n")
        rows = []
        for key in t41:
            v = r.mean("fold-aligned", key[0], "policy_ms")
            if v is not None:
                rows.append([r.label(key[0], ["fold-aligned"])[0], f"{v:.1f}"])
        say(table(["policy", "ms per action"], rows) if rows else "no `policy_ms` in the JSONs")
    return "\n".join(out) + "\n"


# Every folding preset, as scripts/ffan_canonical.sh runs it: (preset, the JSON's key).
CANONICAL_ROWS = [
    ("ffan", "net"), ("ffan-best", "net_pass2aligned_snap50_bank"), ("ffan-turn", "net_bank_turn"),
    ("ffan-thesis", "net_k3"), ("ffan-gt", "gt"), ("oracle-flow", "oracle"), ("oracle-replay", "replay"),
    ("random", "random"),
]
# A fold-canonical case id is FAMILY-VARIANT, the variant a corner (0-3) or a direction.
VARIANT = re.compile(r"-(?:[0-3]|[xy]-(?:pos|neg))$")


def family(case_id):
    return VARIANT.sub("", case_id)


def median(values):
    v = sorted(values)
    n = len(v)
    return (v[n // 2] if n % 2 else 0.5 * (v[n // 2 - 1] + v[n // 2])) if n else None


def canonical_markdown(r):
    out = []
    say = out.append
    nearest = {}
    for s in ["fold-aligned", "fold-canonical"]:
        path = os.path.join(r.root, f"nearest_{s}.json")
        if os.path.exists(path):
            with open(path) as f:
                nearest[s] = json.load(f)

    say("### `fold-canonical` beside `fold-aligned`\n")
    say("40 cases each, horizon 1, particle distance, mm, mean ± std; `fold-canonical`'s median and success "
        "rates beside it. Every row: `clothcorr eval --policy P --suite S --no-picture --json "
        "out/ffan/eval_S_KEY.json` (scripts/ffan_canonical.sh).\n")
    rows = []
    for name, key in CANONICAL_ROWS:
        lab, pre, priv = r.label(key, ["fold-canonical", "fold-aligned"])
        d = r.load("fold-canonical", key)
        med = succ = "not run"
        if d is not None:
            pd = d.get("summary", {}).get(PD) or {}
            med = f"{pd['median']:.2f}" if pd.get("median") is not None else "—"
            sc = d.get("summary", {}).get("success")
            succ = (f"{100 * sc['at_5mm']:.0f} / {100 * sc['at_10mm']:.0f} / {100 * sc['at_20mm']:.0f} %"
                    if sc else "—")
        rows.append([lab, pre or f"`{name}`", priv, r.cell("fold-aligned", key, PD), r.cell("fold-canonical", key, PD),
                     med, succ, ratio(r, key, ("fold-canonical", PD), ("fold-aligned", PD))])
    say(table(["policy", "preset", "privileged", "fold-aligned", "fold-canonical", "fold-canonical median",
               "fold-canonical success @ 5 / 10 / 20 mm", "canonical / aligned"], rows))

    say("\nThe pick bank of `ffan-best` and `ffan-turn` is retrieval: it looks picks and places up among the "
        "training folds of `data/ffan-fold-aligned-8192`. How near those folds are to each suite's goals, "
        "`clothcorr suite nearest --suite S --data data/ffan-fold-aligned-8192 --json out/ffan/nearest_S.json` "
        "(the suite's judged distance from each goal to the nearest training goal, mm):\n")
    rows = []
    for s in ["fold-aligned", "fold-canonical"]:
        n = nearest.get(s)
        if n is None:
            rows.append([f"`{s}`", "not run", "", "", ""])
        else:
            rows.append([f"`{s}`", str(n["samples"]), f"{n['median_nearest_mm']:.2f}", f"{n['min_nearest_mm']:.2f}",
                         f"{n['max_nearest_mm']:.2f}"])
    say(table(["suite", "training goals", "nearest training goal, median mm", "min", "max"], rows))

    say("\n### `fold-canonical` per fold family\n")
    say("Mean particle distance over each family's cases, mm; the nearest training goal's median per family "
        "beside it ([tasks.md](tasks.md#fold-canonical) describes the families).\n")
    fams = []
    for s in [nearest.get("fold-canonical")] + [r.load("fold-canonical", k) for _, k in CANONICAL_ROWS]:
        for c in (s or {}).get("cases", []):
            if family(c["id"]) not in fams:
                fams.append(family(c["id"]))
    head = ["family", "cases", "nearest training goal, median"] + [f"`{name}`" for name, _ in CANONICAL_ROWS]
    rows = []
    for fam in fams:
        near = [c["nearest_mm"] for c in (nearest.get("fold-canonical") or {}).get("cases", []) if family(c["id"]) == fam]
        row = [f"`{fam}`", "", f"{median(near):.2f}" if near else "not run"]
        count = len(near)
        for _, key in CANONICAL_ROWS:
            d = r.load("fold-canonical", key)
            vals = [c[PD] for c in (d or {}).get("cases", []) if family(c["id"]) == fam]
            count = count or len(vals)
            row.append(f"{sum(vals) / len(vals):.2f}" if vals else "not run")
        row[1] = str(count)
        rows.append(row)
    say(table(head, rows) if rows else "not run (no fold-canonical JSONs: scripts/ffan_canonical.sh)")
    return "\n".join(out) + "\n"


def write_section(path, text, section="main"):
    begin, end = MARKERS[section]
    with open(path) as f:
        doc = f.read()
    if begin not in doc or end not in doc:
        sys.exit(f"{path} has no `{begin}` ... `{end}` section to replace")
    head, rest = doc.split(begin, 1)
    _, tail = rest.split(end, 1)
    new = f"{head}{begin}\n\n{text}\n{end}{tail}"
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        f.write(new)
    os.replace(tmp, path)
    print("wrote", path)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dir", nargs="?", default="out/ffan", help="folder of the eval JSONs (default out/ffan)")
    ap.add_argument("--write", metavar="FILE", help="replace FILE's ffan_tables section instead of printing")
    ap.add_argument("--timings", action="store_true", help="add policy_ms per action on fold-aligned")
    ap.add_argument("--section", choices=["all", "main", "canonical"], default="all",
                    help="which tables to make (default all)")
    ap.add_argument("--markdown", action="store_true", help="accepted for clarity; the output is always Markdown")
    a = ap.parse_args()
    if not os.path.isdir(a.dir):
        sys.exit(f"no {a.dir}: run scripts/ffan_gt_suites.sh, scripts/ffan_net_suites.sh or scripts/ffan_canonical.sh first")
    r = Results(a.dir)
    sections = ["main", "canonical"] if a.section == "all" else [a.section]
    for section in sections:
        text = markdown(r, a.timings) if section == "main" else canonical_markdown(r)
        if a.write:
            write_section(a.write, text, section)
        else:
            sys.stdout.write(text)


if __name__ == "__main__":
    main()
