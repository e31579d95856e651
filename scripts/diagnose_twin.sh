#!/usr/bin/env bash
# `agent diagnose` on every run of one seed of a twin experiment, each from its last checkpoint,
# with a twin server of its own:
#   scripts/diagnose_twin.sh DIR SEED   -> DIR/diagnose-seedSEED.txt   (DIR: e.g. results/baxter/pilot)
# AGENT picks the binary (target/release/agent), PORT the server's loopback port (7949).
set -euo pipefail
dir=${1:?usage: scripts/diagnose_twin.sh DIR SEED}
seed=${2:-0}
port=${PORT:-7949}
key=rlenv/diag-$$
out=$dir/diagnose-seed$seed.txt
MUJOCO_GL=egl .venv/bin/python -m envserver serve py_envs/BaxterInsertionTwin-v0 --key "$key" \
    --listen "tcp/127.0.0.1:$port" >/dev/null 2>&1 &
server=$!
trap 'kill $server 2>/dev/null || true; wait $server 2>/dev/null || true' EXIT
echo "# ${AGENT:-target/release/agent} diagnose --run $dir/<method>/seed$seed --trace 1; $(date -u +%F)" >"$out"
for run in "$dir"/*/seed"$seed"; do
  method=$(basename "$(dirname "$run")")
  { echo; echo "## $method"; } >>"$out"
  "${AGENT:-target/release/agent}" diagnose --env "$key" --connect "tcp/127.0.0.1:$port" --connect-timeout 60 \
      --run "$run" --trace 1 >>"$out" 2>&1
done
cat "$out"
