#!/usr/bin/env bash
# Run (or resume) several sweeps on the GPU host one after another within $1 seconds in all, then
# pack every results directory into $OUT in pieces under 15 MB (also once a minute meanwhile).
# Usage on the device: scripts/gpu_sweeps.sh SECONDS SWEEP.toml [SWEEP.toml ...]
# Prefix it with SEGWALK_SOURCE_COMMIT=<the host's `git rev-parse HEAD`>: the device's copy carries the
# landed main's .git, so records would name that commit (sweep/runtime.py git_info).
# Each sweep's directory is runs/<file stem>_gpu.
set -uo pipefail
limit=${1:?seconds}; shift
export XLA_FLAGS=--xla_gpu_triton_gemm_any=true
# What travels to the device is at most 64 MiB: this repository (~29 MiB) and .whl. The wheels of
# ../shared/tools/device-wheels are ~36 MiB, so leave pyopengl's (3 MB; rendering only) out of
# .whl; MUJOCO_GL=disable keeps mujoco from looking for it.
export MUJOCO_GL=disable
# The compilation cache travels with the results (compiles took 1-3 minutes a call): a next call
# that carries runs/jax_cache and lands on the same card kind skips them (another kind misses).
export SEGWALK_CACHE_DIR=$PWD/runs/jax_cache
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
end=$((SECONDS + limit))
dirs=()
# Pack every results directory into $OUT (pieces under 15 MB), replacing the last pack whole.
pack() {
  local have=(); for d in "${dirs[@]}"; do [ -d "$d" ] && have+=("$d"); done
  # The cache only while it is small: it must fit the next call's carry beside the wheels.
  [ -d runs/jax_cache ] && [ "$(du -sm runs/jax_cache | cut -f1)" -le 20 ] && have+=(runs/jax_cache)
  [ "${#have[@]}" -gt 0 ] || return 0
  mkdir -p "$OUT/.next" && rm -f "$OUT"/.next/*
  tar cf - "${have[@]}" 2>/dev/null | gzip -1 | split -b 15m - "$OUT/.next/sweeps_gpu.tgz."
  local rc=("${PIPESTATUS[@]}")  # tar 1: a file changed while read (a later pack has it whole)
  [ "${rc[0]}" -le 1 ] && [ "${rc[1]}" -eq 0 ] && [ "${rc[2]}" -eq 0 ] || return 0
  rm -f "$OUT"/sweeps_gpu.tgz.* && mv "$OUT"/.next/* "$OUT"/ && rmdir "$OUT/.next"
}
# If the call is cut off before the end (the device's time ran out), the last minute's pack
# still comes back: every finished chunk is in it, and resume continues from there.
for sweep in "$@"; do dirs+=("runs/$(basename "$sweep" .toml)_gpu"); done
(while sleep 60; do pack; done) & packer=$!
for sweep in "$@"; do
  dir=runs/$(basename "$sweep" .toml)_gpu
  left=$((end - SECONDS)); [ "$left" -gt 20 ] || { echo "no time left for $sweep"; continue; }
  # RESUME_ARGS (e.g. "--segments 3"): options for a resume, such as running one robot's half first.
  # shellcheck disable=SC2206
  if [ -f "$dir/manifest.json" ]; then cmd=(resume "$dir" ${RESUME_ARGS:-}); else cmd=(run "$sweep" --out "$dir"); fi
  echo "== $sweep ($left s left)"
  timeout -s INT "$left" python3 -m segwalk_mjx.cli "${cmd[@]}" --device gpu --no-progress 2>&1 | grep -v "import warp\|import mujoco_warp"
  echo "exit ${PIPESTATUS[0]}"
  [ -f "$dir/trials.parquet" ] && python3 -m segwalk_mjx.cli report "$dir" 2>&1 | tail -2
done
kill "$packer" 2>/dev/null; wait "$packer" 2>/dev/null
pack
ls -la "$OUT"
