#!/usr/bin/env bash
# The curve of fine-tuning steps against Clean success (issue 26): each point METHOD:STEPS is its own fine-tune of
# the run folder's base (a full cosine schedule of STEPS, not a snapshot of a longer run, whose learning rate would
# still be high), on the fine-tuning demos, training seed SEED; then Clean Suite 1 (against the constant chunk) and
# Clean Suite 2 on every benchmark segment (2 trials). A point at the profile's own steps and seed 0 is the study's
# seed-0 run (RUN/train/METHOD, its Clean records in RUN/eval/METHOD, which the pipeline's eval stage completes with
# the other regimes). Two jobs at a time, one thread each; resumable (training resumes its checkpoint, evaluation
# its records, finished work is skipped).
#   bash scripts/finetune_curve.sh [RUN (runs/quick)] [OUT (results/base/finetune)] [POINTS] [SEED (0)]
set -euo pipefail
cd "$(dirname "$0")/.."
RUN=${1:-runs/quick} OUT=${2:-results/base/finetune} SEED=${4:-0}
POINTS=${3:-"vanilla:600 vanilla:1200 vanilla:2400 egr:600 egr:1200"}
PY=.venv/bin/python
PROFILE_STEPS=$($PY -c "from egr_ms.profiles import get_profile; print(get_profile('quick').train.steps)")
flags() { $PY -c "import sys; from egr_ms.profiles import RUNNABLE_METHODS; print(' '.join(RUNNABLE_METHODS[sys.argv[1]]))" "$1"; }
folder() {  # $1 method, $2 steps: the run's folder and its evaluation folder
    if [ "$2" = "$PROFILE_STEPS" ] && [ "$SEED" = 0 ]; then
        echo "$RUN/train/$1 $RUN/eval/$1"
    else
        echo "$RUN/finetune/$1_s$2_seed$SEED $RUN/finetune/$1_s$2_seed$SEED/eval"
    fi
}
point() {  # $1 method, $2 steps
    read -r run ev < <(folder "$1" "$2")
    if [ ! -f "$run/policy.pt" ]; then
        mkdir -p "$run"
        # shellcheck disable=SC2046
        $PY -m egr_ms.train $(flags "$1") --profile quick --init "$RUN/base/policy.pt" --seed "$SEED" \
            --data "$RUN/demos/train" --steps "$2" --out "$run" --threads 1 \
            $([ -f "$run/checkpoint.pt" ] && echo --resume) > "$run/train.log" 2>&1
    fi
    [ -f "$ev/done.json" ] || [ -f "$ev/done" ] && return 0
    mkdir -p "$(dirname "$ev")"  # the log sits beside the evaluation folder
    OMP_NUM_THREADS=1 $PY -m egr_ms.eval --ckpt "$1=$run/policy.pt" --suite all --regime Clean --trials 2 \
        --num-envs 1 --vector sync --benchmark "$RUN/benchmark" --train-data "$RUN/demos/train" --out "$ev" \
        --threads 1 --no-report --quiet > "$ev.log" 2>&1 && touch "$ev/done"
}
running=0
for p in $POINTS; do
    point "${p%%:*}" "${p##*:}" &
    running=$((running + 1))
    if [ "$running" -ge 2 ]; then wait -n; running=$((running - 1)); fi
done
wait
curves=()
for m in $(printf '%s\n' $POINTS | cut -d: -f1 | awk '!seen[$0]++'); do
    args=("$m fine-tuning steps")
    for p in $POINTS; do
        [ "${p%%:*}" = "$m" ] || continue
        read -r _ ev < <(folder "$m" "${p##*:}")
        args+=("${p##*:}=$ev")
    done
    curves+=(--curve "${args[@]}")
done
$PY scripts/learning_curves.py --out "$OUT" "${curves[@]}"
