#!/usr/bin/env bash
# Regenerate training data and retrain shipped RPNN models (`make models`). Two presets:
#   PRESET=general (default)  the conditioned model rpnn-general-k10-w64 (albedo 0.8-1 and
#                             g 0-0.95 as inputs, clouds of 5-2000 mean free paths);
#                             about 1 hour on this 2-core CPU (measured 2026-12-22:
#                             backend/rpnn/neural/models/README.md)
#   PRESET=legacy             the five albedo-0.99, g-0.857 models (about an hour)
# Resumable: data shards and training checkpoints already in WORK are kept, so after an
# interruption run it again. Finished models replace those in INSTALL. `rpnn train` uses
# a GPU through torch when one is present; datagen runs on the CPU (all cores).
#
# Settings come from the environment (legacy: the defaults made the shipped models; general:
# the recipe of docs/rpnn.md, "Conditioning"):
#   RPNN        the CLI                      WORK      data and checkpoints
#   INSTALL     where models go              SHARDS / VALIDATION_SHARDS   clouds
#   POINTS / VALIDATION_POINTS               L_i targets per cloud
#   TRAIN_PATHS / VALIDATION_PATHS           path-traced samples per L_i target
#   DATAGEN_ARGS, TRAIN_ARGS                 extra options (the tests make tiny models)
#   LADDER      "levels:width:epochs ..."    JOBS      trainings at once
#   DATAGEN_JOBS  datagen worker processes (default: nproc; rpnn datagen --jobs)
set -euo pipefail

PRESET=${PRESET:-general}
case "$PRESET" in
    general)
        WORK=${WORK:-out/models-general}; SHARDS=${SHARDS:-4000}; TRAIN_PATHS=${TRAIN_PATHS:-256}
        VALIDATION_POINTS=${VALIDATION_POINTS:-128}; VALIDATION_PATHS=${VALIDATION_PATHS:-256}
        LADDER=${LADDER:-"10:64:15"}; PREFIX=rpnn-general-; DATAGEN_JSON=datagen-general.json
        LOSS=gamma  # the mean of the noisy targets, not their geometric mean (docs/rpnn.md, "Network and training")
        # What the data covers: albedo, g and cloud sizes are drawn per shard.
        CONDITIONS="--min-albedo 0.8 --phase-g 0 0.95 --cloud-size-mfp 5 2000 --max-bounces 16384" ;;
    legacy)
        WORK=${WORK:-out/models}; SHARDS=${SHARDS:-7200}; TRAIN_PATHS=${TRAIN_PATHS:-512}
        VALIDATION_POINTS=${VALIDATION_POINTS:-256}; VALIDATION_PATHS=${VALIDATION_PATHS:-512}
        LADDER=${LADDER:-"7:128:30 5:64:30 6:64:30 7:32:30 7:64:30"}  # the longest first
        PREFIX=rpnn-; DATAGEN_JSON=datagen.json; CONDITIONS=""; LOSS=log ;;
    *) echo "error: PRESET is '$PRESET'; use general or legacy" >&2; exit 2 ;;
esac
RPNN=${RPNN:-.venv/bin/rpnn}
INSTALL=${INSTALL:-backend/rpnn/neural/models}
VALIDATION_SHARDS=${VALIDATION_SHARDS:-24}
POINTS=${POINTS:-128}
DATAGEN_ARGS="$CONDITIONS ${DATAGEN_ARGS:-}"
TRAIN_ARGS=${TRAIN_ARGS:-}
JOBS=${JOBS:-2}

# shellcheck disable=SC2086  # the *_ARGS variables are option lists
"$RPNN" datagen "$WORK/data/train" --split train --shards "$SHARDS" --points-per-shard "$POINTS" \
    --paths-per-point "$TRAIN_PATHS" --jobs "${DATAGEN_JOBS:-$(nproc)}" $DATAGEN_ARGS
# shellcheck disable=SC2086
"$RPNN" datagen "$WORK/data/validation" --split validation --shards "$VALIDATION_SHARDS" \
    --points-per-shard "$VALIDATION_POINTS" --paths-per-point "$VALIDATION_PATHS" --jobs "${DATAGEN_JOBS:-$(nproc)}" \
    $DATAGEN_ARGS

mkdir -p "$INSTALL"
cp "$WORK/data/train/datagen.json" "$INSTALL/$DATAGEN_JSON"

train_and_install() {  # levels width epochs
    local name="${PREFIX}k$1-w$2"
    # shellcheck disable=SC2086
    "$RPNN" train "$WORK/data/train" "$WORK/data/validation" "$WORK/$name" \
        --levels "$1" --width "$2" --epochs "$3" --loss "$LOSS" --threads 1 $TRAIN_ARGS \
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
