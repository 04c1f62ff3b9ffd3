#!/usr/bin/env bash
# The `paper` preset (ResNet-18 encoders, LSTM 512) on a GPU: a few hundred training episodes
# with `cawm-train train --device wgpu`, then the time per update and the GPU memory.
#
#   scripts/gpu-smoke.sh                 EPISODES=320 VARIANT=byol by default
#   CAWM_TRAIN=path/to/cawm-train scripts/gpu-smoke.sh   a build with --features wgpu
#
# Needs a Vulkan (or Metal / DX12) driver for the GPU: on Linux with an NVIDIA card, the
# proprietary driver's Vulkan ICD (`vulkaninfo --summary` lists the card). Without a GPU, wgpu
# falls back to lavapipe on the CPU: the script then says so, since the figure would mean
# nothing (and the paper preset on 2 CPU cores takes hours). Prints:
#   - the adapter wgpu chose (from vulkaninfo, when installed);
#   - cawm-train's own line: updates, seconds per update (rollouts and periodic evaluations
#     included, the final evaluation not), and burn's device-memory pool (reserved, in use);
#   - env steps per second of the last updates (metrics.csv);
#   - the peak GPU memory nvidia-smi saw (sampled every 0.5 s), on NVIDIA machines.
set -euo pipefail
cd "$(dirname "$0")/.."

EPISODES="${EPISODES:-320}"
VARIANT="${VARIANT:-byol}"
if [ -z "${CAWM_TRAIN:-}" ]; then
    cargo build -p cawm-trainer --release --features wgpu --quiet
    CAWM_TRAIN="${CARGO_TARGET_DIR:-target}/release/cawm-train"
fi
out="$(mktemp -d /tmp/cawm-gpu-smoke.XXXXXX)"
echo "== $(date -u +%FT%TZ), paper preset, $VARIANT, $EPISODES episodes, --device wgpu"
if command -v vulkaninfo >/dev/null; then
    vulkaninfo --summary 2>/dev/null | grep -E 'deviceName|deviceType|driverName' || true
    if vulkaninfo --summary 2>/dev/null | grep -q 'PHYSICAL_DEVICE_TYPE_CPU' &&
        ! vulkaninfo --summary 2>/dev/null | grep -qE 'PHYSICAL_DEVICE_TYPE_(DISCRETE|INTEGRATED)_GPU'; then
        echo "only a CPU Vulkan driver (lavapipe): this is no GPU figure" >&2
    fi
fi
sampler=""
peak_file="$out/nvidia-smi.csv"
if command -v nvidia-smi >/dev/null; then
    nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
    nvidia-smi --query-gpu=memory.used --format=csv,noheader,nounits -lms 500 >"$peak_file" &
    sampler=$!
fi
t0=$(date +%s)
status=0
"$CAWM_TRAIN" train --preset paper --variant "$VARIANT" --device wgpu --seed 0 \
    --episodes "$EPISODES" --set eval_every_episodes=160 --out "$out/run" --quiet \
    >"$out/train.log" 2>&1 || status=$?
[ -n "$sampler" ] && kill "$sampler" 2>/dev/null || true
echo "== wall time $(( $(date +%s) - t0 )) s (build, device start-up, shader compilation, final evaluation included)"
grep -E '^(references|final evaluation|device )' "$out/train.log" || true
if [ "$status" != 0 ]; then
    echo "cawm-train failed ($status):"; tail -n 20 "$out/train.log"; exit "$status"
fi
python3 - "$out/run/metrics.csv" <<'PY'
import csv, sys
rows = list(csv.DictReader(open(sys.argv[1])))
if rows:
    r = rows[-1]
    print(f"metrics at episode {r['episode']}: {float(r['charts/env_steps_per_s']):.0f} env steps/s "
          f"(last update), {float(r['wall_s']):.1f} s of training")
PY
if [ -s "$peak_file" ]; then
    echo "peak GPU memory (nvidia-smi, whole card): $(sort -n "$peak_file" | tail -n 1) MiB"
fi
echo "run folder: $out/run"
