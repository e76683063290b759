#!/usr/bin/env python3
"""Killing the long jobs: SIGKILL and SIGINT against `gen`, every resumable `train` kind,
`train pickbank` and `eval --json`, then a read-only output folder and a full disk.

For each job kind: one uninterrupted reference run, then runs killed with SIGKILL at random
(seeded) times, each followed by a rerun of the same command (a resume), until at least
--kills kills have landed; whenever a run completes, its outputs are checked against the
reference and the folder is started afresh. After every kill the files on disk are checked
(every .npz's CRCs, every JSON parses, every .safetensors is whole); after every completion:
no temporary or partial file is left, datasets are byte-identical to the reference with every
sample once, a training run's curve is the reference's steps/rounds with every row a resume
kept (it resumed from its last checkpoint), and the HAC trainer (which claims exact resume)
ends with the reference's bits. Once per kind a SIGINT must stop the job with exit code 130
and a message saying how to resume, and the rerun must complete.

Python 3 standard library only. Needs root for the tmpfs tests (skipped otherwise).

    python3 scripts/reliability/kill_jobs.py            # builds the release binary first
    python3 scripts/reliability/kill_jobs.py --kills 20 --seed 1 --bin PATH

Writes the summary to out/reliability/kill_jobs.json.
"""

import argparse
import json
import os
import random
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
import zipfile
import zlib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
RUN_TIMEOUT_S = 300
# Warnings (a regenerated shard, a removed temporary file) go to the log; no backtraces.
ENV = {**os.environ, "RUST_LOG": "warn", "RUST_BACKTRACE": "0"}


def error_line(stderr):
    """The error and its innermost cause, from a run's stderr."""
    lines = [line.strip() for line in stderr.strip().splitlines() if line.strip()]
    head = next((line[line.index("Error:"):] for line in lines if "Error:" in line), "")
    return f"{head} ... {lines[-1]}" if lines and head and lines[-1] != head else head


# ---------------------------------------------------------------------------------------------
# Files


def tree(d):
    """Relative path -> bytes of every file under d."""
    out = {}
    for p in sorted(Path(d).rglob("*")):
        if p.is_file():
            out[str(p.relative_to(d))] = p.read_bytes()
    return out


def leftovers(d):
    """Temporary or partial files and folders under d (names our writers use while writing)."""
    bad = []
    for p in Path(d).rglob("*"):
        n = p.name
        if n.endswith((".tmp", ".new", ".old", ".prev", ".partial")) or n.startswith(".clothcorr-"):
            bad.append(str(p.relative_to(d)))
    return sorted(bad)


def npy_array(data):
    """(dtype descr, shape, raw bytes) of a .npy file's bytes."""
    assert data[:6] == b"\x93NUMPY", "not a .npy"
    major = data[6]
    if major == 1:
        (hlen,) = struct.unpack("<H", data[8:10])
        start = 10
    else:
        (hlen,) = struct.unpack("<I", data[8:12])
        start = 12
    header = eval(data[start : start + hlen].decode("latin1"), {"__builtins__": {}})  # noqa: S307
    return header["descr"], header["shape"], data[start + hlen :]


def sample_index(npz_path):
    with zipfile.ZipFile(npz_path) as z:
        descr, shape, raw = npy_array(z.read("sample_index.npy"))
    assert descr == "<i8", descr
    return list(struct.unpack(f"<{shape[0]}q", raw[: 8 * shape[0]]))


def check_whole(d):
    """Problems of the files under d: every .npz's CRCs, every JSON parses, every safetensors
    is as long as its header says. Temporary files are skipped (the next run removes them)."""
    problems = []
    for p in sorted(Path(d).rglob("*")):
        if not p.is_file() or p.name.startswith(".clothcorr-"):
            continue
        if any(part.endswith((".new", ".old")) for part in p.relative_to(d).parts[:-1]):
            continue  # a checkpoint being written / the one being replaced: not read by a resume
        rel = p.relative_to(d)
        try:
            if p.suffix == ".npz":
                with zipfile.ZipFile(p) as z:
                    bad = z.testzip()
                    if bad is not None:
                        problems.append(f"{rel}: entry {bad} fails its CRC")
            elif p.suffix == ".json":
                json.loads(p.read_text())
            elif p.suffix == ".safetensors":
                data = p.read_bytes()
                (n,) = struct.unpack("<Q", data[:8])
                header = json.loads(data[8 : 8 + n])
                end = max(
                    (v["data_offsets"][1] for k, v in header.items() if k != "__metadata__"),
                    default=0,
                )
                if len(data) != 8 + n + end:
                    problems.append(f"{rel}: {len(data)} bytes, header says {8 + n + end}")
        except Exception as e:  # noqa: BLE001 - any failure to read is the finding
            problems.append(f"{rel}: {type(e).__name__}: {e}")
    return problems


def tensors(path):
    """name -> (dtype, shape, bytes) of a .safetensors file. Its bytes are not compared: burn
    writes the header's metadata in hash order, which differs between identical runs."""
    data = Path(path).read_bytes()
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8 : 8 + n])
    body = data[8 + n :]
    return {k: (v["dtype"], tuple(v["shape"]), body[v["data_offsets"][0] : v["data_offsets"][1]])
            for k, v in header.items() if k != "__metadata__"}


def strip_timing(x):
    """A JSON value without its wall-clock fields (they differ between any two runs)."""
    timing = {"seconds", "wall_s", "policy_ms", "sim_ms"}
    if isinstance(x, dict):
        return {k: strip_timing(v) for k, v in x.items() if k not in timing}
    if isinstance(x, list):
        return [strip_timing(v) for v in x]
    return x


def csv_without_seconds(text):
    rows = [line.split(",") for line in text.strip().splitlines()]
    if not rows or "seconds" not in rows[0]:
        return rows
    k = rows[0].index("seconds")
    return [r[:k] + r[k + 1 :] for r in rows]


# ---------------------------------------------------------------------------------------------
# Job kinds


class Job:
    """A job kind: its command on an output folder, and how its final outputs are judged."""

    def __init__(self, name, argv, kind, resumable=True, out_is_file=False, note=""):
        self.name = name
        self.argv = argv  # function(out) -> list of arguments
        self.kind = kind  # gen | train | hac | pickbank | eval
        self.resumable = resumable
        self.out_is_file = out_is_file
        self.note = note
        self.same_bits = None

    def out_dir(self, base):
        return base / "out"

    def progress(self, out):
        """The curve a resume must keep (rows on disk now), or None."""
        if self.kind == "train":
            states = list(out.glob("*_state.json"))
            if states:
                try:
                    return json.loads(states[0].read_text())["curve"]
                except Exception:  # noqa: BLE001
                    return None
        if self.kind == "hac":
            for name in ["", ".old"]:
                for s in out.glob(f"*_checkpoint{name}/state.json"):
                    try:
                        return json.loads(s.read_text())["curve"]
                    except Exception:  # noqa: BLE001
                        return None
        return None

    def compare(self, out, ref):
        """Problems of a completed run's folder `out` against the reference folder `ref`."""
        problems = []
        lo = leftovers(out)
        if lo:
            problems.append(f"left behind: {lo}")
        problems += check_whole(out)
        a, b = tree(out), tree(ref)
        if self.kind == "gen":
            if a != b:
                diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
                problems.append(f"not byte-identical to the uninterrupted run: {diff}")
            seen = []
            for p in sorted(out.glob("shard_*.npz")):
                seen += sample_index(p)
            count = json.loads((out / "manifest.json").read_text())["count"]
            if sorted(seen) != list(range(count)):
                problems.append(f"samples lost or duplicated: {len(seen)} for {count}")
        elif self.kind in ("pickbank",):
            if a != b:
                problems.append("pick bank differs from the uninterrupted run's")
        elif self.kind == "eval":
            got = json.loads((out / "eval.json").read_text())
            want = json.loads((ref / "eval.json").read_text())
            if strip_timing(got) != strip_timing(want):
                problems.append("eval JSON differs from the uninterrupted run's (timings aside)")
        elif self.kind == "train":
            if set(a) != set(b):
                problems.append(f"files {sorted(a)} != {sorted(b)}")
            (sa,) = list(out.glob("*_state.json"))
            (sb,) = list(ref.glob("*_state.json"))
            ga, gb = json.loads(sa.read_text()), json.loads(sb.read_text())
            if ga["step"] != gb["step"]:
                problems.append(f"ended at step {ga['step']}, not {gb['step']}")
            steps_a = [r["step"] for r in ga["curve"]]
            steps_b = [r["step"] for r in gb["curve"]]
            if steps_a != steps_b:
                problems.append(f"curve steps {steps_a} != {steps_b}")
            # Weights and state of one checkpoint: the CRC-32 the state records is the file's.
            for name, crc in ga.get("weights_crc", {}).items():
                if zlib.crc32((out / name).read_bytes()) != crc:
                    problems.append(f"{name} is not the weights the state records")
            # Not claimed bit-exact across a resume (Adam's moments restart), so only noted.
            self.same_bits = all(
                tensors(out / k) == tensors(ref / k) for k in a if k.endswith(".safetensors"))
        elif self.kind == "hac":
            # Exact resume is claimed: the shipped weights' tensors, the replay buffer, the
            # state and the curves (timings aside) are the uninterrupted run's. The burn
            # records (.bpk) hold random parameter ids and are not compared byte for byte.
            if set(a) != set(b):
                problems.append(f"files {sorted(a)} != {sorted(b)}")
            for k in sorted(set(a) & set(b)):
                if k.endswith(".safetensors") and tensors(out / k) != tensors(ref / k):
                    problems.append(f"{k}: tensors are not the uninterrupted run's bits")
                if k.endswith(("replay.npz", "curve.png")) and a[k] != b[k]:
                    problems.append(f"{k} is not the uninterrupted run's bytes")
            for k in a:
                if k.endswith("state.json") and k in b:
                    if strip_timing(json.loads(a[k])) != strip_timing(json.loads(b[k])):
                        problems.append(f"{k} differs (timings aside)")
                if k.endswith("curve.csv") and k in b:
                    if csv_without_seconds(a[k].decode()) != csv_without_seconds(b[k].decode()):
                        problems.append(f"{k} differs (seconds aside)")
        return problems


def jobs(work):
    fold, corr = work / "data_fold", work / "data_corr"
    suites = work / "suites"
    common = ["--steps", "8", "--checkpoint-every", "2", "--val-samples", "1", "--seed", "3"]
    return [
        Job("gen fold", lambda o: ["gen", "--kind", "fold", "--count", "12", "--shard-size", "1",
                                   "--seed", "5", "--out", str(o)], "gen"),
        Job("gen corr", lambda o: ["gen", "--kind", "corr", "--goals", "single-step", "--points",
                                   "100", "--count", "12", "--shard-size", "1", "--seed", "5",
                                   "--out", str(o)], "gen"),
        Job("train flownet", lambda o: ["train", "flownet", "--data", str(fold), "--out", str(o)]
            + common, "train"),
        Job("train picknet", lambda o: ["train", "picknet", "--data", str(fold), "--out", str(o)]
            + common, "train"),
        Job("train corrnet", lambda o: ["train", "corrnet", "--data", str(corr), "--points", "100",
                                        "--out", str(o)] + common, "train"),
        Job("train picknet-visible", lambda o: ["train", "picknet-visible", "--data", str(corr),
                                                "--out", str(o)] + common, "train"),
        Job("train hac", lambda o: ["train", "hac", "--task", "fold", "--input", "gt", "--out",
                                    str(o), "--rounds", "6", "--envs", "1", "--demo-rounds", "1",
                                    "--bc-updates", "2", "--learning-starts", "2", "--batch", "2",
                                    "--points", "50", "--width-divisor", "16", "--eval-every",
                                    "3", "--eval-episodes", "1", "--checkpoint-every", "2",
                                    "--seed", "3"], "hac"),
        Job("train pickbank", lambda o: ["train", "pickbank", "--data", str(fold), "--out", str(o)],
            "pickbank", resumable=False, note="one file at the end: a rerun starts again"),
        Job("eval --json", lambda o: ["eval", "--policy", "random", "--suite", "fold-aligned",
                                      "--cases", "3", "--no-picture", "--data", str(suites),
                                      "--json", str(o / "eval.json")], "eval", resumable=False,
            note="no per-case resume: a rerun evaluates again (seconds)"),
    ]


# ---------------------------------------------------------------------------------------------
# Running


def start(binary, argv, log):
    return subprocess.Popen([str(binary)] + argv, stdout=log, stderr=log, cwd=ROOT,
                            env=ENV)


def run_to_end(binary, argv, log_path):
    with open(log_path, "ab") as log:
        p = start(binary, argv, log)
        rc = p.wait(timeout=RUN_TIMEOUT_S)
    return rc


def kill_campaign(binary, job, work, kills_wanted, rng, log_path):
    """SIGKILL at random points until kills_wanted kills have landed; returns the row."""
    ref = work / "ref" / job.name.replace(" ", "_")
    ref.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    rc = run_to_end(binary, job.argv(ref), log_path)
    t_ref = time.monotonic() - t0
    row = {"job": job.name, "reference_s": round(t_ref, 2), "kills": 0, "resumes": 0,
           "completions": 0, "failures": []}
    if rc != 0:
        row["failures"].append(f"reference run exited {rc}")
        return row
    if job.kind in ("train", "hac", "eval"):
        # Is the trainer deterministic at all? A second uninterrupted run, tensor for tensor.
        # (For eval, the second run's time is the one to kill in: the first made the suite.)
        ref2 = work / "ref2" / job.name.replace(" ", "_")
        ref2.mkdir(parents=True, exist_ok=True)
        t0 = time.monotonic()
        run_to_end(binary, job.argv(ref2), log_path)
        if job.kind == "eval":
            t_ref = time.monotonic() - t0
            row["reference_s"] = round(t_ref, 2)
        else:
            row["uninterrupted_runs_identical"] = all(
                tensors(p) == tensors(ref2 / p.relative_to(ref))
                for p in ref.glob("*.safetensors"))
    episode = 0
    out = work / "killed" / job.name.replace(" ", "_") / f"ep{episode}"
    out.mkdir(parents=True, exist_ok=True)
    fresh = True
    while row["kills"] < kills_wanted:
        before = job.progress(out)
        with open(log_path, "ab") as log:
            p = start(binary, job.argv(out), log)
            delay = rng.uniform(0.0, t_ref * 1.1)
            try:
                p.wait(timeout=delay)
            except subprocess.TimeoutExpired:
                pass
            if not fresh:
                row["resumes"] += 1
            if p.poll() is None:
                p.send_signal(signal.SIGKILL)
                p.wait()
                row["kills"] += 1
                fresh = False
                # Whatever is on disk now must be whole; temporaries are for the next run.
                for prob in check_whole(out):
                    row["failures"].append(f"after kill {row['kills']}: {prob}")
                after = job.progress(out)
                if before and after is not None and after[: len(before)] != before:
                    row["failures"].append(f"after kill {row['kills']}: rows of the last "
                                           "checkpoint were lost or rewritten")
                continue
        rc = p.returncode
        if rc != 0:
            row["failures"].append(f"a resume exited {rc} (see {log_path.name})")
            break
        after = job.progress(out)
        if before and after is not None and after[: len(before)] != before:
            row["failures"].append("the completed run did not keep the checkpoint's rows "
                                   "(it did not resume from its last checkpoint)")
        row["completions"] += 1
        row["failures"] += [f"episode {episode}: {p}" for p in job.compare(out, ref)]
        episode += 1
        out = work / "killed" / job.name.replace(" ", "_") / f"ep{episode}"
        out.mkdir(parents=True, exist_ok=True)
        fresh = True
    # The last episode, killed at least once: finish it and judge it too.
    if not fresh:
        rc = run_to_end(binary, job.argv(out), log_path)
        row["resumes"] += 1
        if rc != 0:
            row["failures"].append(f"the final resume exited {rc}")
        else:
            row["completions"] += 1
            row["failures"] += [f"episode {episode}: {p}" for p in job.compare(out, ref)]
    return row


def sigint_check(binary, job, work, log_path, t_ref):
    """One SIGINT part-way: exit code 130, the resume message, whole files, a rerun completes."""
    ref = work / "ref" / job.name.replace(" ", "_")
    out = work / "sigint" / job.name.replace(" ", "_")
    result = {"rc": None, "message": False, "rerun_ok": False, "problems": []}
    # Part-way through; a job of a few tens of ms (pickbank) is only interruptible between the
    # process's start (SIGINT kills it before main installs the handler: rc -2) and its end.
    delays = [f * t_ref for f in (0.5, 0.3, 0.15, 0.05)] + [0.012, 0.016, 0.02, 0.025, 0.03]
    for delay in delays:
        shutil.rmtree(out, ignore_errors=True)
        out.mkdir(parents=True)
        p = subprocess.Popen([str(binary)] + job.argv(out), stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, cwd=ROOT, env=ENV)
        time.sleep(delay)
        p.send_signal(signal.SIGINT)
        stdout, stderr = p.communicate(timeout=RUN_TIMEOUT_S)
        with open(log_path, "ab") as log:
            log.write(stdout + stderr)
        result["rc"] = p.returncode
        result["delay_s"] = round(delay, 3)
        if p.returncode in (0, -signal.SIGINT):
            continue  # it finished before the signal landed, or it was still starting
        text = stderr.decode(errors="replace")
        result["message"] = "interrupted by SIGINT" in text and "rerun the same command" in text
        break
    if result["rc"] != 130:
        result["problems"].append(f"exit code {result['rc']}, not 130")
    if not result["message"]:
        result["problems"].append("no message saying how to resume")
    lo = leftovers(out)
    if lo:
        result["problems"].append(f"left behind after SIGINT: {lo}")
    result["problems"] += check_whole(out)
    rc = run_to_end(binary, job.argv(out), log_path)
    result["rerun_ok"] = rc == 0
    if rc == 0:
        result["problems"] += job.compare(out, ref)
    else:
        result["problems"].append(f"the rerun exited {rc}")
    return result


# ---------------------------------------------------------------------------------------------
# Read-only folder, full disk


def mount_tmpfs(path, size):
    path.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                       capture_output=True)
    return r.returncode == 0


def umount(path):
    subprocess.run(["umount", str(path)], capture_output=True)


def disk_checks(binary, work, log_path, gen_job):
    rows = []
    ro = work / "ro"
    if not mount_tmpfs(ro, "1M"):
        return [{"check": "read-only and full disk", "result": "SKIPPED",
                 "detail": "mount -t tmpfs is not permitted here"}]
    try:
        subprocess.run(["mount", "-o", "remount,ro", str(ro)], check=True)
        cases = [
            ("gen into a read-only folder", ["gen", "--kind", "fold", "--count", "2",
                                             "--out", str(ro / "g")]),
            ("train flownet into a read-only folder",
             ["train", "flownet", "--data", str(work / "data_fold"), "--out", str(ro / "m"),
              "--steps", "2", "--checkpoint-every", "1", "--val-samples", "1"]),
            ("eval --json into a read-only folder",
             ["eval", "--policy", "random", "--suite", "fold-aligned", "--cases", "1",
              "--no-picture", "--data", str(work / "suites"), "--json", str(ro / "e.json")]),
        ]
        for name, argv in cases:
            r = subprocess.run([str(binary)] + argv, capture_output=True, cwd=ROOT, env=ENV)
            err = r.stderr.decode(errors="replace")
            files = [str(p) for p in ro.rglob("*")]
            clear = "Read-only file system" in err and ("cannot" in err or "writing" in err
                                                         or "Error" in err)
            ok = r.returncode not in (0, 130) and not files and clear
            rows.append({"check": name, "result": "PASS" if ok else "FAIL",
                         "detail": f"exit {r.returncode}; files left: {files}; "
                                   f"error: {error_line(err)}"})
    finally:
        umount(ro)
    full = work / "full"
    if not mount_tmpfs(full, "1M"):
        return rows
    try:
        # 12 shards of about 117 kB do not fit in 1 MiB.
        out = full / "g"
        argv = gen_job.argv(out)
        r = subprocess.run([str(binary)] + argv, capture_output=True, cwd=ROOT, env=ENV)
        err = r.stderr.decode(errors="replace")
        lo, whole = leftovers(out), check_whole(out)
        ok = r.returncode not in (0, 130) and "No space left on device" in err and not lo \
            and not whole
        rows.append({"check": "gen onto a full disk (1 MiB tmpfs)", "result": "PASS" if ok else "FAIL",
                     "detail": f"exit {r.returncode}; left behind: {lo}; problems: {whole}; "
                               f"error: {error_line(err)}"})
        # Space freed: the same command resumes and ends with the reference's bytes.
        subprocess.run(["mount", "-o", "remount,size=8M", str(full)], check=True)
        rc = run_to_end(binary, argv, log_path)
        probs = gen_job.compare(out, work / "ref" / gen_job.name.replace(" ", "_")) if rc == 0 \
            else [f"exit {rc}"]
        rows.append({"check": "gen resumed after space is freed", "result": "FAIL" if probs else "PASS",
                     "detail": "; ".join(probs) or "byte-identical to the uninterrupted run"})
    finally:
        umount(full)
    return rows


# ---------------------------------------------------------------------------------------------


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kills", type=int, default=20, help="SIGKILLs per job kind (at least)")
    ap.add_argument("--seed", type=int, default=1, help="seed of the kill times")
    ap.add_argument("--bin", type=Path, help="the clothcorr binary (default: build it)")
    ap.add_argument("--only", help="run only the job kinds whose name contains this")
    ap.add_argument("--json", type=Path, default=ROOT / "out" / "reliability" / "kill_jobs.json")
    ap.add_argument("--keep", action="store_true", help="keep the work folder")
    args = ap.parse_args()

    if args.bin is None:
        target = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
        subprocess.run(["cargo", "build", "--release", "-p", "clothcorr"], cwd=ROOT, check=True)
        binary = target / "release" / "clothcorr"
    else:
        binary = args.bin.resolve()
    work = Path(tempfile.mkdtemp(prefix="clothcorr-kill-"))
    log_path = work / "runs.log"
    rng = random.Random(args.seed)
    started = time.monotonic()
    # The training data every train kind reads (made once, uninterrupted).
    for argv in (["gen", "--kind", "fold", "--count", "12", "--shard-size", "4", "--seed", "2",
                  "--out", str(work / "data_fold")],
                 ["gen", "--kind", "corr", "--goals", "single-step", "--points", "100",
                  "--count", "12", "--shard-size", "4", "--seed", "2",
                  "--out", str(work / "data_corr")]):
        if run_to_end(binary, argv, log_path) != 0:
            sys.exit(f"making the training data failed; see {log_path}")
    all_jobs = [j for j in jobs(work) if not args.only or args.only in j.name]
    rows, ref_times = [], {}
    for job in all_jobs:
        t = time.monotonic()
        row = kill_campaign(binary, job, work, args.kills, rng, log_path)
        ref_times[job.name] = row["reference_s"]
        row["sigint"] = sigint_check(binary, job, work, log_path, row["reference_s"])
        row["failures"] += [f"SIGINT: {p}" for p in row["sigint"]["problems"]]
        row["resumable"] = job.resumable
        if job.same_bits is not None:
            row["last_episode_same_weights_as_uninterrupted"] = job.same_bits
        row["note"] = job.note
        row["result"] = "PASS" if not row["failures"] else "FAIL"
        row["seconds"] = round(time.monotonic() - t, 1)
        rows.append(row)
        print(f"{job.name:<24} {row['kills']:>5} kills {row['resumes']:>5} resumes "
              f"{row['completions']:>3} completions  {row['result']}", flush=True)
        for f in row["failures"][:10]:
            print(f"    {f}", flush=True)
    gen_job = next(j for j in jobs(work) if j.name == "gen fold")
    if not args.only or "gen fold" in [j.name for j in all_jobs]:
        if "gen fold" not in ref_times:
            kill_campaign(binary, gen_job, work, 0, rng, log_path)
        disk = disk_checks(binary, work, log_path, gen_job)
    else:
        disk = []
    total = round(time.monotonic() - started, 1)

    print()
    print(f"{'job kind':<24} {'kills':>5} {'resumes':>7} {'done':>4} {'SIGINT':>12}  result")
    for r in rows:
        s = r["sigint"]
        sig = f"rc {s['rc']}{' msg' if s['message'] else ''}"
        print(f"{r['job']:<24} {r['kills']:>5} {r['resumes']:>7} {r['completions']:>4} "
              f"{sig:>12}  {r['result']}")
    for d in disk:
        print(f"{d['check']:<48} {d['result']}  ({d['detail']})")
    print(f"total {total} s, seed {args.seed}, work folder {work}")
    doc = {"seed": args.seed, "kills_per_kind": args.kills, "total_s": total,
           "binary": str(binary), "jobs": rows, "disk": disk}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.json.with_suffix(".json.partial")
    tmp.write_text(json.dumps(doc, indent=2))
    tmp.replace(args.json)
    print(f"wrote {args.json}")
    ok = all(r["result"] == "PASS" for r in rows) and all(d["result"] != "FAIL" for d in disk)
    if not args.keep and ok:
        shutil.rmtree(work, ignore_errors=True)
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
