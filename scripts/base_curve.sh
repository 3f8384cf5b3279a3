#!/usr/bin/env bash
# The curve of base steps against Clean success (issue 26): Clean Suite 2 on every benchmark segment (2 trials each)
# of the base's snapshots (the pretrain stage keeps eight, base/policy_step<N>.pt, and base/policy.pt at the end),
# two evaluations at a time, one thread each, then the plot and table (scripts/learning_curves.py).
# Resumable: an evaluation continues its records, a finished one is skipped.
#   bash scripts/base_curve.sh [RUN (runs/quick)] [OUT (results/base/curve)] [STEPS ("2000 4000 6000 8000")]
set -euo pipefail
cd "$(dirname "$0")/.."
RUN=${1:-runs/quick} OUT=${2:-results/base/curve} STEPS=${3:-"2000 4000 6000 8000"}
PY=.venv/bin/python
LAST=$($PY -c "import sys, torch; print(torch.load(sys.argv[1], weights_only=False)['step'])" "$RUN/base/policy.pt")
evaluate() {  # $1: steps
    local ckpt="$RUN/base/policy_step$1.pt"
    [ "$1" = "$LAST" ] && ckpt="$RUN/base/policy.pt"
    [ -f "$ckpt" ] || { echo "base_curve: $ckpt is missing" >&2; return 2; }
    [ -f "$RUN/base_curve/s$1/done" ] && return 0
    OMP_NUM_THREADS=1 $PY -m egr_ms.eval --ckpt "vanilla=$ckpt" --suite 2 --regime Clean --trials 2 --num-envs 1 \
        --vector sync --benchmark "$RUN/benchmark" --out "$RUN/base_curve/s$1" --threads 1 --no-report --quiet \
        > "$RUN/base_curve/s$1.log" 2>&1 && touch "$RUN/base_curve/s$1/done"
}
mkdir -p "$RUN/base_curve"
running=0
for s in $STEPS; do
    evaluate "$s" &
    running=$((running + 1))
    if [ "$running" -ge 2 ]; then wait -n; running=$((running - 1)); fi
done
wait
points=()
for s in $STEPS; do points+=("$s=$RUN/base_curve/s$s"); done
$PY scripts/learning_curves.py --out "$OUT" --curve "base steps" "${points[@]}"
