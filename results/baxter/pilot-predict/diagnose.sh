#!/usr/bin/env bash
# `agent diagnose` on every run of the pilot on the embedding with the prediction term, of one seed, each from its last checkpoint, with a twin
# server of its own:   results/baxter/pilot-predict/diagnose.sh SEED   -> results/baxter/pilot-predict/diagnose-seedSEED.txt
set -euo pipefail
seed=${1:-0}
port=${PORT:-7979}
out=results/baxter/pilot-predict/diagnose-seed$seed.txt
MUJOCO_GL=egl .venv/bin/python -m envserver serve py_envs/BaxterInsertionTwin-v0 --key rlenv/pilot-pred-diag \
    --listen "tcp/127.0.0.1:$port" >/dev/null 2>&1 &
server=$!
trap 'kill $server 2>/dev/null || true; wait $server 2>/dev/null || true' EXIT
echo "# ${AGENT:-target/release/agent} diagnose --run results/baxter/pilot-predict/<method>/seed$seed --trace 1; $(date -u +%F)" >"$out"
for run in results/baxter/pilot-predict/*/seed"$seed"; do
  method=$(basename "$(dirname "$run")")
  { echo; echo "## $method"; } >>"$out"
  "${AGENT:-target/release/agent}" diagnose --env rlenv/pilot-pred-diag --connect "tcp/127.0.0.1:$port" --connect-timeout 60 \
      --run "$run" --trace 1 >>"$out" 2>&1
done
cat "$out"
