#!/usr/bin/env bash
# Regenerate the training data and retrain the five shipped RPNN models (`make models`).
# About an hour on a 2-core CPU: ~27 min of data, then ~28 min of training, two models at
# a time on one core each. Resumable: data shards and training checkpoints already in WORK
# are kept, so after an interruption run it again. Finished models replace those in INSTALL.
#
# Settings come from the environment (the defaults are what the shipped models used):
#   RPNN        the CLI                      WORK      data and checkpoints (out/models)
#   INSTALL     where models go              SHARDS / VALIDATION_SHARDS   clouds
#   POINTS / VALIDATION_POINTS               L_i targets per cloud
#   TRAIN_PATHS / VALIDATION_PATHS           path-traced samples per L_i target
#   DATAGEN_ARGS, TRAIN_ARGS                 extra options (the tests make tiny models)
#   LADDER      "levels:width:epochs ..."    JOBS      trainings at once
set -euo pipefail

RPNN=${RPNN:-.venv/bin/rpnn}
WORK=${WORK:-out/models}
INSTALL=${INSTALL:-backend/rpnn/neural/models}
SHARDS=${SHARDS:-7200}
VALIDATION_SHARDS=${VALIDATION_SHARDS:-24}
POINTS=${POINTS:-128}
VALIDATION_POINTS=${VALIDATION_POINTS:-256}
TRAIN_PATHS=${TRAIN_PATHS:-512}
VALIDATION_PATHS=${VALIDATION_PATHS:-512}
DATAGEN_ARGS=${DATAGEN_ARGS:-}
TRAIN_ARGS=${TRAIN_ARGS:-}
LADDER=${LADDER:-"7:128:30 5:64:30 6:64:30 7:32:30 7:64:30"}  # the longest first
JOBS=${JOBS:-2}

# shellcheck disable=SC2086  # the *_ARGS variables are option lists
"$RPNN" datagen "$WORK/data/train" --split train --shards "$SHARDS" --points-per-shard "$POINTS" \
    --paths-per-point "$TRAIN_PATHS" $DATAGEN_ARGS
# shellcheck disable=SC2086
"$RPNN" datagen "$WORK/data/validation" --split validation --shards "$VALIDATION_SHARDS" \
    --points-per-shard "$VALIDATION_POINTS" --paths-per-point "$VALIDATION_PATHS" $DATAGEN_ARGS

mkdir -p "$INSTALL"
cp "$WORK/data/train/datagen.json" "$INSTALL/datagen.json"

train_and_install() {  # levels width epochs
    local name="rpnn-k$1-w$2"
    # shellcheck disable=SC2086
    "$RPNN" train "$WORK/data/train" "$WORK/data/validation" "$WORK/$name" \
        --levels "$1" --width "$2" --epochs "$3" --threads 1 $TRAIN_ARGS \
        | tee -a "$WORK/$name.train.log" | sed -u "s/^/$name  /"  # -a: a resumed run adds to the log
    cp "$WORK/$name/model.safetensors" "$INSTALL/$name.safetensors"
    cp "$WORK/$name/model.json" "$INSTALL/$name.json"
    cp "$WORK/$name/loss.png" "$INSTALL/$name.loss.png"
    cp "$WORK/$name.train.log" "$INSTALL/$name.train.log"
}

# A failed training stops the script (wait -n returns its status) and its siblings.
trap 'kill $(jobs -pr) 2>/dev/null || true' EXIT
running=0
for entry in $LADDER; do
    if (( running >= JOBS )); then wait -n; running=$((running - 1)); fi
    IFS=: read -r levels width epochs <<< "$entry"
    train_and_install "$levels" "$width" "$epochs" &
    running=$((running + 1))
done
while (( running > 0 )); do wait -n; running=$((running - 1)); done
echo "models in $INSTALL; measure them with: $RPNN bench rpnn --models $INSTALL/rpnn-*.safetensors"
