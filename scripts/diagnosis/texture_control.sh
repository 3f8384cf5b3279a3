#!/usr/bin/env bash
# Control for the patterned table tops (results/texture_control/): the quick profile's vanilla run again, with
# plain tops (the env option plain_tables), then Suite 1 on the same benchmark segments beside the quick run's vanilla.
# Needs a finished quick run (bash scripts/quick.sh) for its benchmark and its vanilla records.
set -euo pipefail
cd "$(dirname "$0")/../.."
RUN=runs/texture_control QUICK=runs/quick
for need in "$QUICK/benchmark/benchmark.json" results/scratch/eval/vanilla/suite1.jsonl; do
    [ -f "$need" ] || { echo "texture_control: $need is missing; run bash scripts/quick.sh first" >&2; exit 2; }
done
bash scripts/setup.sh
export OMP_NUM_THREADS=1
PY=.venv/bin/python
$PY -m egr_ms.collect --task all --episodes 20 --seed 0 --out "$RUN/demos/train" --num-workers 2 \
    --env-option plain_tables=true
$PY -m egr_ms.train --profile quick --scratch --steps 5000 --data "$RUN/demos/train" --out "$RUN/train/vanilla_plain" \
    $([ -f "$RUN/train/vanilla_plain/checkpoint.pt" ] && echo --resume)
$PY -m egr_ms.eval --ckpt vanilla_plain="$RUN/train/vanilla_plain/policy.pt" --suite 1 --regime all \
    --benchmark "$QUICK/benchmark" --out "$RUN/eval/vanilla_plain" --no-report --threads 1 --env-option plain_tables=true
mkdir -p results/texture_control/vanilla_plain
cp "$RUN/eval/vanilla_plain/suite1.jsonl" "$RUN/train/vanilla_plain/metrics.csv" results/texture_control/vanilla_plain/
$PY -m egr_ms.eval report --results results/texture_control/vanilla_plain results/scratch/eval/vanilla \
    --out results/texture_control/report
