#!/usr/bin/env bash
# Run (or resume) sweeps/paper.toml on the GPU host for at most $1 seconds, then pack its results
# directory runs/paper_gpu into $OUT: scripts/gpu_sweeps.sh with the one sweep.
# Usage on the device: scripts/gpu_paper.sh SECONDS
# Prefix it with SEGWALK_SOURCE_COMMIT=<the host's `git rev-parse HEAD`>: the device's copy carries the
# landed main's .git, so records would name that commit (sweep/runtime.py git_info).
exec "$(dirname "$0")/gpu_sweeps.sh" "${1:-540}" sweeps/paper.toml
