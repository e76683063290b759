#!/usr/bin/env python3
"""Compares `clothcorr eval --json` files of two runs, ignoring what may differ between runs
(timings) and fields one of them may lack (privileged, privileged_info, policy_config): the same
actions and metrics in every case, or the first difference. Standard library only.

    python3 scripts/compare_evals.py OLD.json NEW.json [OLD2.json NEW2.json ...]

Exit status 0 when every pair is identical.
"""
import json
import sys

VOLATILE_TOP = {"wall_s", "privileged", "privileged_info", "policy_config"}
VOLATILE_ROW = {"policy_ms", "sim_ms"}


def comparable(doc):
    doc = {k: v for k, v in doc.items() if k not in VOLATILE_TOP}
    doc["cases"] = [{k: v for k, v in c.items() if k not in VOLATILE_ROW} for c in doc["cases"]]
    doc["summary"] = {k: v for k, v in doc["summary"].items() if k not in VOLATILE_ROW}
    return doc


def first_difference(a, b, path=""):
    if type(a) is not type(b):
        return path or "/"
    if isinstance(a, dict):
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                return f"{path}/{k}"
            d = first_difference(a[k], b[k], f"{path}/{k}")
            if d:
                return d
        return None
    if isinstance(a, list):
        if len(a) != len(b):
            return f"{path} (length {len(a)} vs {len(b)})"
        for i, (x, y) in enumerate(zip(a, b)):
            d = first_difference(x, y, f"{path}[{i}]")
            if d:
                return d
        return None
    return None if a == b else path


def main(args):
    if len(args) < 2 or len(args) % 2:
        print(__doc__)
        return 2
    status = 0
    for old, new in zip(args[::2], args[1::2]):
        with open(old) as f:
            a = comparable(json.load(f))
        with open(new) as f:
            b = comparable(json.load(f))
        diff = first_difference(a, b)
        mean = b["summary"]["particle_distance_mm"]["mean"]
        if diff:
            status = 1
            print(f"DIFFERENT {new} ({b['policy']}): first at {diff}")
        else:
            print(f"identical {new} ({b['policy']}, {len(b['cases'])} cases, {mean:.4f} mm)")
    return status


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
