#!/usr/bin/env bash
# `agent diagnose` on an oracle run's last checkpoint, with the twin served as the run was:
#   results/baxter/oracle/diagnose.sh NAME [agent diagnose flags...]   -> results/baxter/oracle/NAME/diagnose.txt
set -euo pipefail
name=$1
shift
out=results/baxter/oracle/$name
port=${PORT:-7692}
kwargs=${ENV_KWARGS:-'{"state": true}'}
PYTHONPATH=results/baxter/oracle MUJOCO_GL=egl .venv/bin/python -m envserver serve "${ENV_ID:-py_envs/BaxterInsertionTwin-v0}" --key "rlenv/oracle-diag" \
    --listen "tcp/127.0.0.1:$port" --env-kwargs "$kwargs" >/dev/null 2>&1 &
server=$!
trap 'kill $server 2>/dev/null || true; wait $server 2>/dev/null || true' EXIT
"${AGENT:-target/release/agent}" diagnose --env rlenv/oracle-diag --connect "tcp/127.0.0.1:$port" --connect-timeout 60 \
    --run "$out" "$@" >"$out/diagnose.txt" 2>&1
cat "$out/diagnose.txt"
