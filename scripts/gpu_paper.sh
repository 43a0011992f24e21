#!/usr/bin/env bash
# Run (or resume) sweeps/paper.toml on the GPU host for at most $1 seconds, then pack its results
# directory runs/paper_gpu into $OUT: scripts/gpu_sweeps.sh with the one sweep.
# Usage on the device: scripts/gpu_paper.sh SECONDS
exec "$(dirname "$0")/gpu_sweeps.sh" "${1:-540}" sweeps/paper.toml
