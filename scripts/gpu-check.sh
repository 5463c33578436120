#!/usr/bin/env bash
# What a reviewer with a GPU machine runs first: a release build, the adapter posemble picked, and the quick
# benchmark table (add --full for SurfEmb's sizes: 224-px crops, m = 50 000, 10 000 hypotheses, N = 1, 5, 10).
# Prints one table; JSON goes to out/gpu-check/.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
. scripts/env.sh
cargo build --release --quiet --bin posemble
bin=target/release/posemble
mkdir -p out/gpu-check
"$bin" info > out/gpu-check/info.json
mode=(--quick)
if [[ "${1:-}" == "--full" ]]; then mode=(); fi
"$bin" bench "${mode[@]}" --out out/gpu-check/bench.json > out/gpu-check/bench-cli.json 2> out/gpu-check/bench.log
echo "== posemble gpu-check ($(date -u +%FT%TZ)) =="
grep -E '"(name|backend|device_type|driver|driver_info)"' out/gpu-check/info.json | sed 's/^ */  /'
sed -n '/^adapter:/,$p' out/gpu-check/bench.log
echo "JSON: out/gpu-check/info.json out/gpu-check/bench.json"
