#!/bin/sh
# Runs every benchmark of docs/benchmarks.md in turn and saves each one's raw output as
# out/bench/NAME.txt (plus out/bench/machine.txt: commit, CPU, cores, load). Run from anywhere;
# it works in the repository root.
#
#   sh scripts/benchmarks.sh                 # all of them (about an hour on 2 cores)
#   sh scripts/benchmarks.sh sim geom nets   # only these groups
#   DRY_RUN=1 sh scripts/benchmarks.sh       # print the commands instead of running them
#
# Groups: sim vision geom tasks nets bank eval gen torch. A benchmark that fails (a missing tool,
# a missing model file) is reported and the rest still run; the exit status is 1 if any failed.
# Environment: PY (python with torch + torch_geometric for the PyTorch comparison, default
# /work/pyref/bin/python; the `torch` group is skipped without it), FOLD_RUNS (runs of the
# ten-fold profiling harness, default 5), BIG=1 (also corrnet/n2000/b8: 7.2 GB, several minutes).
# Timings on a shared or virtual machine drift; compare builds only in runs alternated in the
# same minutes (docs/benchmarks.md).

cd "$(dirname "$0")/.." || exit 1
OUT=out/bench
PY=${PY:-/work/pyref/bin/python}
FOLD_RUNS=${FOLD_RUNS:-5}
WANT=${*:-"sim vision geom tasks nets bank eval gen torch"}
B=target/release/clothcorr
failed=""

[ -n "$DRY_RUN" ] || mkdir -p "$OUT"

# run NAME CMD...: CMD's stdout and stderr into $OUT/NAME.txt, with the load before and after.
run() {
  name=$1
  shift
  if [ -n "$DRY_RUN" ]; then
    echo "$name: $*"
    return 0
  fi
  echo "== $name: $*"
  {
    echo "# $*"
    echo "# start $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg 2>/dev/null)"
  } > "$OUT/$name.txt"
  "$@" >> "$OUT/$name.txt" 2>&1
  status=$?
  echo "# end $(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg 2>/dev/null) status $status" \
    >> "$OUT/$name.txt"
  if [ "$status" -ne 0 ]; then
    echo "   failed (status $status), see $OUT/$name.txt"
    failed="$failed $name"
  fi
}

wanted() {
  case " $WANT " in *" $1 "*) return 0 ;; *) return 1 ;; esac
}

# One line per field, so that the figures can be matched to the machine and the code.
machine() {
  echo "commit $(git rev-parse HEAD 2>/dev/null) $(git status --porcelain 2>/dev/null | wc -l) changed files"
  echo "date $(date -u +%FT%TZ)"
  echo "cpu $(grep -m1 'model name' /proc/cpuinfo 2>/dev/null | cut -d: -f2-)"
  echo "cores $(nproc 2>/dev/null)"
  echo "flags avx512f:$(grep -c -m1 avx512f /proc/cpuinfo 2>/dev/null) avx2:$(grep -c -m1 avx2 /proc/cpuinfo 2>/dev/null)"
  echo "load $(cut -d' ' -f1-3 /proc/loadavg 2>/dev/null)"
  echo "rustc $(rustc --version 2>/dev/null)"
}

if [ -z "$DRY_RUN" ]; then
  machine > "$OUT/machine.txt"
fi

# The binary and the profiling harness, built once (not timed).
if wanted sim || wanted eval || wanted gen; then
  run build cargo build --release
fi

if wanted sim; then
  # The corner fold, median of 20, with and without self-collision; then 2 environments.
  run sim_bench "$B" sim bench
  run sim_bench_envs2 "$B" sim bench --envs 2
  run build_fold_example cargo build --release -p clothcorr-sim --example fold
  if command -v perf > /dev/null 2>&1 || [ -n "$DRY_RUN" ]; then
    i=1
    while [ "$i" -le "$FOLD_RUNS" ]; do
      run "sim_fold_perf_$i" perf stat -e task-clock target/release/examples/fold
      i=$((i + 1))
    done
  else
    echo "== sim_fold_perf: skipped (no perf)"
  fi
  run sim_criterion cargo bench -p clothcorr-sim --bench sim
fi

if wanted vision; then
  run vision_render cargo bench -p clothcorr-vision --bench render
fi

if wanted geom; then
  run geom cargo bench -p clothcorr-geom --bench geom
fi

if wanted tasks; then
  run tasks_metrics cargo bench -p clothcorr-tasks --bench metrics
fi

if wanted nets; then
  run nets_flownet env BENCH_REPS=7 cargo bench -p clothcorr-nets --bench models -- flownet
  run nets_picknet env BENCH_REPS=7 cargo bench -p clothcorr-nets --bench models -- picknet
  run nets_probe env BENCH_REPS=7 cargo bench -p clothcorr-nets --bench models -- probe
  run nets_corrnet_n400 env BENCH_REPS=5 cargo bench -p clothcorr-nets --bench models -- corrnet/n400
  run nets_corrnet_n2000_b1 env BENCH_REPS=3 cargo bench -p clothcorr-nets --bench models -- corrnet/n2000/b1
  if [ -n "$BIG" ]; then
    run nets_corrnet_n2000_b8 env BENCH_REPS=1 cargo bench -p clothcorr-nets --bench models -- corrnet/n2000/b8
  fi
  run nets_layers cargo bench -p clothcorr-nets --bench layers
fi

if wanted bank; then
  # Needs models/pick_bank.npz; makes data/suites/fold-aligned on first use.
  run bank cargo bench -p clothcorr-policies --bench bank
fi

if wanted eval; then
  # Per-action policy time: `summary.policy_ms` (per episode; one action per fold-aligned case).
  for p in ffan ffan-best ffan-turn; do
    run "eval_fold-aligned_$p" "$B" eval --policy "$p" --suite fold-aligned --no-picture \
      --json "$OUT/eval_fold-aligned_$p.json"
  done
fi

if wanted gen; then
  [ -n "$DRY_RUN" ] || rm -rf "$OUT/gen-fold"
  run gen_fold_48 "$B" gen --kind fold --count 48 --seed 0 --out "$OUT/gen-fold" --shard-size 16
fi

if wanted torch; then
  if [ -x "$PY" ] || [ -n "$DRY_RUN" ]; then
    # Ours and PyTorch's FlowNet3d alternated, two rounds (the comparison in docs/nets.md).
    run nets_vs_torch env PY="$PY" sh scripts/reference/nets_vs_torch.sh
    run torch_flownet_1thread "$PY" scripts/reference/bench_torch.py flownet --threads 1
    run torch_flownet_1thread_sdpa "$PY" scripts/reference/bench_torch.py flownet --threads 1 --sdpa
    run torch_layers "$PY" scripts/reference/bench_torch.py layers
  else
    echo "== torch: skipped ($PY not found; see scripts/reference/README.md)"
  fi
fi

if [ -z "$DRY_RUN" ]; then
  echo "raw outputs in $OUT/"
fi
if [ -n "$failed" ]; then
  echo "failed:$failed"
  exit 1
fi
