#!/usr/bin/env bash
# One run of the tensor-library comparison (issue 13): candle, burn-flex and PyTorch CPU, one after the other on the
# same machine, twice in alternating order, then burn-ndarray once (it is 10-30x slower; REPS_NDARRAY, default 1).
# Prints JSON lines. PyTorch comes from a throw-away venv (TORCH_PY, default /tmp/torchvenv/bin/python:
# python3 -m venv /tmp/torchvenv && /tmp/torchvenv/bin/pip install torch numpy).
set -euo pipefail
cd "$(dirname "$0")"
REPS=${REPS:-3}
PY=${TORCH_PY:-/tmp/torchvenv/bin/python}
cargo build --release -q
BIN=target/release/nets-lib-bench
for round in 1 2; do
  for lib in candle burn-flex torch; do
    if [ "$lib" = torch ]; then "$PY" nets_lib.py "$REPS"; else "$BIN" "$lib" "$REPS" || echo "{\"lib\":\"$lib\",\"error\":true}"; fi
  done
done
"$BIN" burn-ndarray "${REPS_NDARRAY:-1}" || echo '{"lib":"burn-ndarray","error":true}'
