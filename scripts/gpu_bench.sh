#!/usr/bin/env bash
# The GPU benchmarks docs/BENCHMARKS.md lists as still to measure, in its order, within $1 seconds
# in all: each record goes to $OUT/<name>.json (its log to $OUT/bench_log.txt); a bench that
# would not finish in the time left is skipped, not cut off half way.
# Usage on the device: scripts/gpu_bench.sh SECONDS
# Prefix it with SEGWALK_SOURCE_COMMIT=<the host's `git rev-parse HEAD`>: the device's copy carries the
# landed main's .git, so records would name that commit (sweep/runtime.py git_info).
set -uo pipefail
limit=${1:?seconds}
export XLA_FLAGS=--xla_gpu_triton_gemm_any=true
# What travels to the device is at most 64 MiB: this repository (~29 MiB) and .whl. The wheels of
# ../shared/tools/device-wheels are ~36 MiB, so leave pyopengl's (3 MB; rendering only) out of
# .whl; MUJOCO_GL=disable keeps mujoco from looking for it. Once the repository passed 32 MiB that
# was not enough: scripts/slim_wheels.py drops mujoco-mjx's test data (6.5 MB) from its wheel.
export MUJOCO_GL=disable
end=$((SECONDS + limit))
log=$OUT/bench_log.txt
bench() {  # NAME NEEDED_SECONDS ARGS...
  local name=$1 need=$2; shift 2
  local left=$((end - SECONDS))
  if [ "$left" -lt "$need" ]; then echo "skipped $name: $left s left, needs ~$need" | tee -a "$log"; return; fi
  echo "== $name ($left s left)" | tee -a "$log"
  timeout -s INT "$left" python3 -m segwalk_mjx.cli bench "$@" --out "$OUT/$name.json" 2>&1 \
    | grep -v "import warp\|import mujoco_warp" >> "$log"
  echo "exit ${PIPESTATUS[0]} after $((SECONDS - (end - left))) s" | tee -a "$log"
}
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee -a "$log"
# Measured on 2026-12-22 (docs/BENCHMARKS.md, the section at the top): the hexapod with CPU rows,
# the solver and contact-cap levers. Still to measure: the rate of 2 / 4 iterations with hinge
# armature 1e-3 on the model as it stands, the 8-segment engine at the sweeps' chunk
# size (validate borrows the 3-segment batch curve for it), and the bare mjx.step ceilings.
bench gpu_8seg_arm_it2 90 --segments 8 --terrains rough --batches 4096 --seconds 1 --skip-cpu --skip-bare --skip-feet-only --iterations 2 --ls-iterations 4 --flex-armature 1e-3
bench gpu_8seg_1000 140 --segments 8 --terrains rough --batches 1000 4096 --seconds 1 --skip-cpu --skip-bare --skip-feet-only
bench gpu_3seg_bare 150 --segments 3 --terrains rough --batches 8192 --seconds 1 --skip-cpu --skip-feet-only
bench gpu_8seg_bare 150 --segments 8 --terrains rough --batches 4096 --seconds 1 --skip-cpu --skip-feet-only
tail -60 "$log"
