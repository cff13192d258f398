#!/usr/bin/env bash
# Regenerate the training data and retrain the five shipped RPNN models (`make models`).
# About an hour on a 2-core CPU: ~37 min of data, then 3-8 min per model.
# Resumable: data shards and training checkpoints already in WORK are kept, so after an
# interruption run it again. The finished models replace those in INSTALL.
#
# Settings come from the environment (the defaults are what the shipped models used):
#   RPNN        the CLI                      WORK      data and checkpoints (out/models)
#   INSTALL     where models go              SHARDS / VALIDATION_SHARDS   clouds
#   DATAGEN_ARGS, TRAIN_ARGS                 extra options (the tests make tiny models)
#   LADDER      "levels:width:epochs ..."
set -euo pipefail

RPNN=${RPNN:-.venv/bin/rpnn}
WORK=${WORK:-out/models}
INSTALL=${INSTALL:-samples/models}
SHARDS=${SHARDS:-1200}
VALIDATION_SHARDS=${VALIDATION_SHARDS:-24}
DATAGEN_ARGS=${DATAGEN_ARGS:-}
TRAIN_ARGS=${TRAIN_ARGS:-}
LADDER=${LADDER:-"5:64:30 6:64:30 7:32:40 7:64:40 7:128:40"}

# shellcheck disable=SC2086  # the *_ARGS variables are option lists
"$RPNN" datagen "$WORK/data/train" --split train --shards "$SHARDS" $DATAGEN_ARGS
"$RPNN" datagen "$WORK/data/validation" --split validation --shards "$VALIDATION_SHARDS" $DATAGEN_ARGS

mkdir -p "$INSTALL"
cp "$WORK/data/train/datagen.json" "$INSTALL/datagen.json"
for entry in $LADDER; do
    IFS=: read -r levels width epochs <<< "$entry"
    name="rpnn-k$levels-w$width"
    # shellcheck disable=SC2086
    "$RPNN" train "$WORK/data/train" "$WORK/data/validation" "$WORK/$name" \
        --levels "$levels" --width "$width" --epochs "$epochs" --threads 1 $TRAIN_ARGS \
        | tee -a "$WORK/$name.train.log"  # -a: a resumed run adds to the log
    cp "$WORK/$name/model.safetensors" "$INSTALL/$name.safetensors"
    cp "$WORK/$name/model.json" "$INSTALL/$name.json"
    cp "$WORK/$name/loss.png" "$INSTALL/$name.loss.png"
    cp "$WORK/$name.train.log" "$INSTALL/$name.train.log"
done
echo "models in $INSTALL; measure them with: $RPNN bench rpnn --models $INSTALL/rpnn-*.safetensors"
