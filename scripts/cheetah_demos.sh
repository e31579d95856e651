#!/usr/bin/env bash
# Cheetah from pixels, step 1: demonstrations as the paper made them. Train DDPG (OU,
# Q critic) on cheetah's *state* while the env server records every episode (exploration and
# evaluation alike), keep 50 representative complete episodes (evenly spaced ranks of return),
# and pretrain the embedding (3 stacked latents) and Ψ on their pixels. Resumable: rerun to go on.
# OU keeps dt 1, the default when the committed demonstrations were made: at today's default of
# 0.01 the state learner explores too little and its best of 40 episodes returns 11, not 133.
# PRETRAINED names the embedding's directory, PRETRAIN_FLAGS adds flags to its pretraining
# (e.g. PRETRAIN_FLAGS="--predict 5" PRETRAINED=runs/cheetah/pretrained-predict). HOLDOUT=DIR
# links the recordings that were not chosen there and scores Ψ on them (`pretrain --holdout`).
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=${MUJOCO_GL:-egl}
AGENT=${AGENT:-target/release/agent}
OUT=runs/cheetah
PRETRAINED=${PRETRAINED:-$OUT/pretrained}
PRETRAIN_FLAGS=${PRETRAIN_FLAGS:-}
HOLDOUT=${HOLDOUT:-}
EPISODES=${EPISODES:-40}
PORT=${PORT:-7620}
mkdir -p "$OUT"
if [ ! -f "$OUT/state-ddpg/checkpoint/trainer.json" ] || ! grep -q "^$((EPISODES - 1))," "$OUT/state-ddpg/metrics.csv"; then
  .venv/bin/python -m envserver serve py_envs/CheetahPixels-v0 --key rlenv/cheetah-state \
    --listen "tcp/127.0.0.1:$PORT" --record "$OUT/recordings" > "$OUT/server.log" 2>&1 &
  SERVER=$!
  trap 'kill $SERVER 2>/dev/null || true; wait $SERVER 2>/dev/null || true' EXIT
  $AGENT train --env rlenv/cheetah-state --connect "tcp/127.0.0.1:$PORT" --connect-timeout 60 \
    --obs-key state --explore ou --ou-dt 1 --critic q --episodes "$EPISODES" --iterations 1000 \
    --checkpoint-every 5 --out "$OUT/state-ddpg" --resume
  kill $SERVER; wait $SERVER 2>/dev/null || true
  trap - EXIT
fi
rm -rf "$OUT/demos"
.venv/bin/python -m py_envs.demos --from "$OUT/recordings" --out "$OUT/demos" --count 50 --min-steps 420
if [ -n "$HOLDOUT" ]; then
  rm -rf "$HOLDOUT"
  mkdir -p "$HOLDOUT"
  for f in "$OUT"/recordings/*.npz; do
    [ -e "$OUT/demos/$(basename "$f")" ] || ln -s "$(realpath "$f")" "$HOLDOUT/"
  done
  PRETRAIN_FLAGS="$PRETRAIN_FLAGS --holdout $HOLDOUT"
fi
# shellcheck disable=SC2086 # PRETRAIN_FLAGS is a list of flags
$AGENT pretrain --demos "$OUT/demos" --out "$PRETRAINED" --image-key pixels --stack 3 \
  --tcn-updates 3000 --psi-updates 5000 $PRETRAIN_FLAGS --force
