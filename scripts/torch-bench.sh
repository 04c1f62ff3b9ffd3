#!/usr/bin/env bash
# The trainer's PPO + BYOL minibatch step (`small`, byol) against the same step in PyTorch, in
# one run, and the ratio table (markdown) with the CPU and the thread counts.
#
#   scripts/torch-bench.sh                 # threads 2 and 1, venv .venv-torch
#   VENV=/path/to/venv THREADS="2" scripts/torch-bench.sh
#   FEATURES=cawm-trainer/x86-v4 scripts/torch-bench.sh   # burn-flex's AVX-512 gemm kernels
#
# Rust side: `cargo bench -p cawm-trainer --bench update -- small/ppo_byol` (criterion; median
# and fastest sample read from target/criterion/.../new/{estimates,sample}.json), with
# RAYON_NUM_THREADS set to the thread count (burn-flex's matmuls run on rayon's global pool).
# PyTorch side: scripts/torch-reference.py --threads N (torch.set_num_threads). For each thread
# count the two run back to back. Not part of `cargo test`: torch is pip-installed into the venv
# (PyPI `torch==2.15.0`, override with TORCH_SPEC) when it cannot be imported there.
# Time it on a quiet machine: both sides use every thread they are given.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
VENV="${VENV:-.venv-torch}"
THREADS="${THREADS:-2 1}"
TORCH_SPEC="${TORCH_SPEC:-torch==2.15.0}"
WARMUP="${WARMUP:-5}"
STEPS="${STEPS:-30}"
FEATURES="${FEATURES:-}"
TARGET="${CARGO_TARGET_DIR:-$ROOT/target}"
CRIT="$TARGET/criterion/small/ppo_byol_minibatch_128_steps/new"

if [ ! -x "$VENV/bin/python" ]; then
    python3 -m venv "$VENV"
fi
PY="$VENV/bin/python"
if ! "$PY" -c "import torch, numpy" 2>/dev/null; then
    echo "pip install $TORCH_SPEC numpy into $VENV" >&2
    "$PY" -m pip install --quiet "$TORCH_SPEC" numpy
fi

# Build first, so that no compilation runs beside the timings.
cargo bench -p cawm-trainer --bench update ${FEATURES:+--features "$FEATURES"} --no-run >&2

results="$(mktemp)"
trap 'rm -f "$results"' EXIT
for t in $THREADS; do
    echo "== Rust (burn-flex), RAYON_NUM_THREADS=$t" >&2
    RAYON_NUM_THREADS="$t" cargo bench -p cawm-trainer --bench update ${FEATURES:+--features "$FEATURES"} \
        -- small/ppo_byol >&2
    "$PY" - "$CRIT" "$t" >>"$results" <<'EOF'
import json, sys
crit, t = sys.argv[1], int(sys.argv[2])
est = json.load(open(f"{crit}/estimates.json"))
sample = json.load(open(f"{crit}/sample.json"))
fastest = min(s / i for s, i in zip(sample["times"], sample["iters"]))
print(json.dumps({"side": "rust", "threads": t, "median_ms": est["median"]["point_estimate"] / 1e6,
                  "min_ms": fastest / 1e6, "samples": len(sample["iters"]),
                  "iters": int(sum(sample["iters"]))}))
EOF
    echo "== PyTorch, torch.set_num_threads($t)" >&2
    "$PY" scripts/torch-reference.py --threads "$t" --warmup "$WARMUP" --steps "$STEPS" --json \
        | "$PY" -c 'import json,sys; d=json.loads(sys.stdin.read()); d["side"]="torch"; print(json.dumps(d))' \
        | tee -a "$results" >&2
done

"$PY" - "$results" "$(rustc --version)" "$(nproc)" "${FEATURES:-default}" <<'EOF'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
rust = {r["threads"]: r for r in rows if r["side"] == "rust"}
torch = {r["threads"]: r for r in rows if r["side"] == "torch"}
cpu = next(iter(torch.values()))["cpu"]
version = next(iter(torch.values()))["torch"]
params = next(iter(torch.values()))
info = {}
for line in open("/proc/cpuinfo"):
    k, _, v = line.partition(":")
    info.setdefault(k.strip(), v.strip())
flags = set(info.get("flags", "").split())
simd = "AVX-512" if "avx512f" in flags else "AVX2" if "avx2" in flags else "no AVX2"
print()
print(f"CPU: {cpu} (family {info.get('cpu family', '?')} model {info.get('model', '?')}, {simd}, "
      f"{sys.argv[3]} logical CPUs); {sys.argv[2]}; torch {version}")
print(f"Step: small/byol, 8 sequences x 16 steps, {params['params_torch']} parameters on both sides "
      f"(Rust count from arch.rs: {params['params_rust']}); cawm-trainer features: {sys.argv[4]}")
print()
print("| threads | Rust burn-flex median ms (min) | PyTorch median ms (min) | Rust / PyTorch |")
print("|---:|---:|---:|---:|")
for t in sorted(rust, reverse=True):
    r, p = rust[t], torch.get(t)
    if p is None:
        continue
    print(f"| {t} | {r['median_ms']:.1f} ({r['min_ms']:.1f}) | {p['median_ms']:.1f} ({p['min_ms']:.1f}) "
          f"| {r['median_ms'] / p['median_ms']:.2f} |")
print()
print("Rust: criterion median of the per-iteration means of its samples (min: fastest sample); "
      "PyTorch: median (min) of single timed steps after warm-up.")
EOF
