#!/usr/bin/env bash
# One state-based oracle run on the Baxter twin: serve the twin with its `state` entry on a free
# loopback port, train `agent train --obs-key state` with the demonstrations, stop the server.
#   results/baxter/oracle/run.sh NAME [agent train flags...]
# Demonstrations first: .venv/bin/python -m py_envs.baxter.collect --state --out runs/oracle/demos --episodes 50 --seed 0
# The run lands in results/baxter/oracle/NAME (metrics.csv, run.json, log; checkpoints are ignored).
set -euo pipefail
name=$1
shift
out=results/baxter/oracle/$name
port=${PORT:-7691}
mkdir -p "$out"
# ENV_ID: the env to serve (oracle_norm:NormalisedStateTwin standardises the state; DEMOS=runs/oracle/demos-norm then).
# ENV_KWARGS replaces the env's kwargs (it must keep "state": true), e.g. to try a geometry.
kwargs=${ENV_KWARGS:-'{"state": true}'}
PYTHONPATH=results/baxter/oracle MUJOCO_GL=egl .venv/bin/python -m envserver serve "${ENV_ID:-py_envs/BaxterInsertionTwin-v0}" --key "rlenv/oracle-$name" \
    --listen "tcp/127.0.0.1:$port" --env-kwargs "$kwargs" \
    >"$out/server-$port.log" 2>&1 &
server=$!
trap 'kill $server 2>/dev/null || true; wait $server 2>/dev/null || true' EXIT
echo "serve ${ENV_ID:-py_envs/BaxterInsertionTwin-v0} --env-kwargs $kwargs; agent train --obs-key state --demos ${DEMOS:-runs/oracle/demos} --demo-successes 5 --threads 1 $*" >"$out/command.txt"
start=$(date +%s)
"${AGENT:-target/release/agent}" train --env "rlenv/oracle-$name" --connect "tcp/127.0.0.1:$port" --connect-timeout 60 \
    --threads 1 --obs-key state --demos "${DEMOS:-runs/oracle/demos}" --demo-successes 5 --out "$out" "$@" \
    2>&1 | tee "$out/log" | grep -v '^\s*$' | tail -3
echo "wall $(( $(date +%s) - start )) s" | tee -a "$out/log"
