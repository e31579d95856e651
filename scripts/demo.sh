#!/usr/bin/env bash
# `make demo`: the main job on the embedded default (Zenoh peer mode on loopback). On the Baxter
# insertion twin: collect 50 demonstrations through the env server, take the embedding and Ψ
# pretrained from their pixels, then train DDPG (Q critic) with constrained latent trajectory
# optimisation and with OU noise, two seeds each, two env servers in parallel; write the learning
# curves (PNG) and the Table-I success table. Everything lands in runs/demo/; rerunning continues
# what is there.
#
# The embedding: by default the one committed in results/baxter/pilot-predict/pretrained, which
# `agent pretrain --tcn-updates 3000 --psi-updates 5000 --predict 5 --seed 0` made from the 50
# demonstrations this collector gives; pretraining it takes longer than the whole demo on 2
# cores. DEMO_PRETRAIN=1 pretrains a new one here instead (about 20-60 minutes more, and another
# embedding moves the results: RESULTS.md).
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=${MUJOCO_GL:-egl}
AGENT=target/release/agent
DEMOS=runs/demo/demos
PRE=runs/demo/pretrained
mkdir -p runs/demo

# The agent is first needed after the demonstrations, which need only Python: build it meanwhile
# (only the binary the demo runs; `make test` builds the test binaries with the same profile).
echo "== building the agent in the background (log: runs/demo/build.log)"
cargo build --release --locked --bin agent >runs/demo/build.log 2>&1 &
BUILD=$!

if [ ! -f "$DEMOS/summary.json" ]; then
  echo "== 1/3 demonstrations: the scripted demonstrator on the twin, recorded by the env server"
  rm -rf "$DEMOS"
  .venv/bin/python -m py_envs.baxter.collect --out "$DEMOS" --episodes 50 --seed 0
else
  echo "== 1/3 demonstrations: reusing $DEMOS"
fi

if ! wait "$BUILD"; then
  tail -n 30 runs/demo/build.log
  echo "building the agent failed (full log: runs/demo/build.log)" >&2
  exit 1
fi
echo "== agent built"

if [ ! -f "$PRE/meta.json" ]; then
  if [ "${DEMO_PRETRAIN:-0}" = 1 ]; then
    echo "== 2/3 pretraining the embedding (Eqs. 1-2) and Ψ (Eq. 5) from the demonstrations' pixels"
    $AGENT pretrain --demos "$DEMOS" --out "$PRE" --tcn-updates 3000 --psi-updates 5000 \
      --predict 5 --seed 0
  else
    echo "== 2/3 the embedding and Ψ pretrained from these demonstrations (results/baxter/pilot-predict/pretrained)"
    mkdir -p "$PRE"
    cp results/baxter/pilot-predict/pretrained/meta.json results/baxter/pilot-predict/pretrained/nets.safetensors "$PRE/"
  fi
else
  echo "== 2/3 pretrained networks: reusing $PRE"
fi

echo "== 3/3 training: constrained trajopt (H=1) vs OU, 2 seeds each, on two twin servers"
$AGENT experiment configs/demo.toml --resume
echo
echo "evaluation returns per episode: runs/demo/experiment/<method>/seed<k>/metrics.csv (eval_return)"
echo "learning curves: runs/demo/experiment/curves.png   success table: runs/demo/experiment/success.md"
