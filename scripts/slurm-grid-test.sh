#!/usr/bin/env bash
# The grid of `cawm-train replicate --emit slurm` on a real (single-node) Slurm must give the
# summary the same grid gives run locally by `cawm-train replicate`.
#
# A `tiny` grid of 2 variants x 2 seeds x 16 episodes on task 3 (with a variant-scoped --set):
#   1. start Slurm on this machine (scripts/slurm-local.sh),
#   2. `replicate --emit slurm`, `sbatch --wait` the job array, `replicate --summarize`,
#   3. the same grid with a local `replicate` into another folder,
#   4. compare: summary.json and summary.csv (the numbers: every run's final success and mean
#      steps, the per-variant means and CIs, the references), every run's final_eval.json, and
#      every run's metrics.csv without its timing columns (wall_s, charts/env_steps_per_s).
# Both grids run each training on 1 thread (--cpus-per-task 1; --jobs 2 on 2 cores), so the
# same seeds give the same numbers.
#
# Needs root, slurm-wlm, munge and python3. CAWM_TRAIN=path/to/cawm-train uses that build
# (CI passes its debug build); otherwise the release build is made here. KEEP=1 keeps the folders.
set -euo pipefail
cd "$(dirname "$0")/.."

if [ -z "${CAWM_TRAIN:-}" ]; then
    cargo build -p cawm-trainer --release --quiet
    CAWM_TRAIN="${CARGO_TARGET_DIR:-target}/release/cawm-train"
fi
CAWM_TRAIN="$(realpath "$CAWM_TRAIN")"
export CAWM_TRAIN

source scripts/slurm-local.sh
export SLURM_CONF="$CAWM_SLURM_DIR/slurm.conf"
started_here=0
if ! sinfo >/dev/null 2>&1; then
    slurm_local_start
    started_here=1
fi
work="$(mktemp -d /tmp/cawm-slurm-grid.XXXXXX)"
cleanup() {
    [ "$started_here" = 1 ] && slurm_local_stop
    if [ "${KEEP:-0}" = 1 ]; then echo "kept $work"; else rm -rf "$work"; fi
}
trap cleanup EXIT

grid=(--preset tiny --variants byol,noise --seeds 2 --episodes 16 --tasks 3
      --set noise:eval_every_episodes=8)
echo "== date $(date -u +%FT%TZ), $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $(nproc) cores"
echo "== $(sinfo --version), cawm-train $("$CAWM_TRAIN" --version | cut -d' ' -f2)"

echo "== 1. the grid as a Slurm job array"
t0=$(date +%s)
"$CAWM_TRAIN" replicate "${grid[@]}" --emit slurm --cpus-per-task 1 --time 00:30:00 "$work/slurm"
grep '^#SBATCH' "$work/slurm/grid.sbatch"
job=$(sbatch --parsable --wait "$work/slurm/grid.sbatch") || {
    echo "the job array failed"; cat "$work"/slurm/slurm/*.out; exit 1; }
echo "job $job finished in $(( $(date +%s) - t0 )) s:"
sacct_out=$(squeue -h -j "$job" 2>/dev/null || true)
[ -z "$sacct_out" ] || echo "$sacct_out"
cat "$work"/slurm/slurm/*.out
"$CAWM_TRAIN" replicate --summarize "$work/slurm"

echo "== 2. the same grid run locally by replicate"
t0=$(date +%s)
"$CAWM_TRAIN" replicate "${grid[@]}" --jobs 2 --out "$work/local"
echo "local grid finished in $(( $(date +%s) - t0 )) s"

echo "== 3. the two summaries"
python3 - "$work/slurm" "$work/local" <<'PY'
import csv, json, pathlib, sys

slurm, local = map(pathlib.Path, sys.argv[1:])
TIMING = {"wall_s", "charts/env_steps_per_s"}
problems = []

def same(what, a, b):
    if a != b:
        problems.append(f"{what} differs:\n  slurm {a}\n  local {b}")

def metrics(p):
    rows = list(csv.DictReader(open(p)))
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]

sj = json.load(open(slurm / "summary.json"))
lj = json.load(open(local / "summary.json"))
same("summary.json", sj, lj)
same("summary.csv", (slurm / "summary.csv").read_text(), (local / "summary.csv").read_text())
runs = sorted(p.name for p in (local / "runs").iterdir() if p.is_dir())
same("run folders", sorted(p.name for p in (slurm / "runs").iterdir() if p.is_dir()), runs)
for r in runs:
    same(f"{r}/final_eval.json", json.load(open(slurm / "runs" / r / "final_eval.json")),
         json.load(open(local / "runs" / r / "final_eval.json")))
    same(f"{r}/metrics.csv (timing columns left out)", metrics(slurm / "runs" / r / "metrics.csv"),
         metrics(local / "runs" / r / "metrics.csv"))
    same(f"{r}/config.toml", (slurm / "runs" / r / "config.toml").read_text(),
         (local / "runs" / r / "config.toml").read_text())

print("| variant | runs | final success (slurm) | final success (local) | mean steps (slurm) | mean steps (local) |")
print("|---|---:|---:|---:|---:|---:|")
for a, b in zip(sj["variants"], lj["variants"]):
    print(f"| {a['variant']} | {a['runs']} | {a['success_mean']} +- {a['success_ci95']} "
          f"| {b['success_mean']} +- {b['success_ci95']} | {a['steps_mean']} +- {a['steps_ci95']} "
          f"| {b['steps_mean']} +- {b['steps_ci95']} |")
for a in sj["runs"]:
    print(f"  {a['variant']} seed {a['seed']}: {a['status']}, success {a['success_rate']}, steps {a['mean_steps']}")
if problems:
    print("DIFFERENT:\n" + "\n".join(problems))
    sys.exit(1)
print(f"EQUAL: summary.json, summary.csv, and {len(runs)} runs' final_eval.json, config.toml and "
      "metrics.csv (timing columns left out)")
PY
