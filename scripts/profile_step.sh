#!/usr/bin/env bash
# Where a served step's CPU goes: `perf` on the Mock server and on a bare Zenoh echo while
# `agent bench step` times both from Rust (BENCHMARKS.md, "Step round trip over Zenoh").
#   scripts/profile_step.sh [OUT_DIR]     (default /tmp/profile-step; needs perf and root or
#                                          perf_event_paranoid <= 1)
# Prints each process's CPU time and context switches per request (perf stat), then its samples
# by shared object and the top symbols (perf record). STEPS sets the timed round trips (5000),
# AGENT the binary (target/release/agent), PORT the first of two loopback ports (17811).
set -euo pipefail
out=${1:-/tmp/profile-step}
steps=${STEPS:-5000}
warmup=200
agent=${AGENT:-target/release/agent}
port=${PORT:-17811}
size=12502 # the step reply of a 64×64 RGB Mock image (bench step's "12 KB")
mkdir -p "$out"
command -v perf >/dev/null || { echo "profile_step.sh: perf is not installed (apt install linux-perf)" >&2; exit 2; }

.venv/bin/python -m envserver serve py_envs/Mock-v0 --key rlenv/prof --listen "tcp/127.0.0.1:$port" \
    --env-kwargs '{"image_shape": [64, 64]}' --max-episode-steps 1000000000 >"$out/server.log" 2>&1 &
server=$!
.venv/bin/python -m envserver echo --key rlbench/echo --reply-bytes $size \
    --listen "tcp/127.0.0.1:$((port + 1))" >"$out/echo.log" 2>&1 &
echo_pid=$!
trap 'kill $server $echo_pid 2>/dev/null || true; wait 2>/dev/null || true' EXIT

bench() {
  "$agent" bench step --env rlenv/prof --connect "tcp/127.0.0.1:$port" --connect-timeout 60 \
      --echo-key rlbench/echo --echo-connect "tcp/127.0.0.1:$((port + 1))" --steps "$steps" --warmup $warmup
}
bench >/dev/null # both servers up and warm before anything is counted

# The bench sends each process steps + warmup requests (plus one reset to the server).
perf stat -e task-clock,context-switches -p $server -o "$out/server.stat" &
stat_server=$!
perf stat -e task-clock,context-switches -p $echo_pid -o "$out/echo.stat" &
stat_echo=$!
sleep 1
bench | tee "$out/bench.txt"
kill -INT $stat_server $stat_echo
wait $stat_server $stat_echo 2>/dev/null || true

perf record -F 2000 -g -p $server -o "$out/server.data" >/dev/null 2>&1 &
rec_server=$!
perf record -F 2000 -g -p $echo_pid -o "$out/echo.data" >/dev/null 2>&1 &
rec_echo=$!
sleep 1
bench >/dev/null
kill -INT $rec_server $rec_echo
wait $rec_server $rec_echo 2>/dev/null || true

# PYSPY=path/to/py-spy (pip install py-spy, a tool of this script only): the server's Python
# stacks too, folded (one line per stack, samples last) into $out/server.pyspy.
if [ -n "${PYSPY:-}" ]; then
  "$PYSPY" record --pid $server --rate 1000 --format raw --nonblocking --duration 12 \
      --output "$out/server.pyspy" >/dev/null 2>&1 &
  spy=$!
  sleep 2
  bench >/dev/null
  wait $spy || true
fi

requests=$((steps + warmup))
for who in server echo; do
  echo
  echo "## $who: per request ($requests requests)"
  awk -v n=$requests '/task-clock/ {gsub(",", "", $1); printf "  CPU %.1f µs\n", $1 * 1000 / n}
       /context-switches/ {gsub(",", "", $1); printf "  context switches %.2f\n", $1 / n}' "$out/$who.stat"
  echo "## $who: samples by shared object"
  perf report -i "$out/$who.data" --no-children --sort dso --stdio -g none 2>/dev/null | grep -v '^#' | grep -v '^$' | head -12 || true
  echo "## $who: top symbols"
  perf report -i "$out/$who.data" --no-children --sort dso,sym --stdio -g none 2>/dev/null \
      | grep -v '^#' | grep -v '^$' | head -25 || true
done | tee "$out/report.txt"
if [ -s "$out/server.pyspy" ]; then
  # Each folded line is "frame;frame;...;leaf count"; a frame reads "function (file:line)".
  .venv/bin/python - "$out/server.pyspy" <<'PY' | tee -a "$out/report.txt"
import collections, sys
own, within, total = collections.Counter(), collections.Counter(), 0
for line in open(sys.argv[1]):
    stack, _, count = line.rstrip().rpartition(" ")
    frames = [f.split(" (")[0] + " (" + f.split(" (")[1].split(":")[0] + ")" for f in stack.split(";") if " (" in f]
    n = int(count)
    total += n
    if frames:
        own[frames[-1]] += n
    for f in set(frames):
        within[f] += n
print(f"\n## server: Python samples ({total}), own time")
for f, n in own.most_common(15):
    print(f"  {100 * n / total:5.1f}%  {f}")
print("## server: Python samples, time within (the function and what it calls)")
for f, n in within.most_common(25):
    print(f"  {100 * n / total:5.1f}%  {f}")
PY
fi
