#!/usr/bin/env bash
# A/B of two driftlab release binaries on the three end-to-end figures BENCHMARKS.md tracks,
# the binaries alternating in the same minutes (A B A B ...), so that a shared or throttled
# host slows both alike:
#   pipeline    `driftlab analyze` of the paper preset (seed 1, 1e7 samples at 100 kHz)
#   upload+job  POST /v1/analyze of the same samples as raw f64 (80 MB) to a running server,
#               until the report is back
#   stream      `driftlab stream --rate max` of the same samples through that server's
#               /v1/stream (4096-sample f32 frames, 64 in flight), an explicit AR(1) model
# Prints one line per run (figure, binary, wall seconds) and, per figure, the median of each
# binary and the ratio new / old.
#
# Usage: scripts/ab_binaries.sh OLD_BINARY NEW_BINARY [ROUNDS]   (ROUNDS default 3)
# Needs curl. Uses a temporary directory, removed at the end.
set -euo pipefail

old=$1
new=$2
rounds=${3:-3}
work=$(mktemp -d)
trap 'kill $(jobs -p) 2>/dev/null || true; rm -rf "$work"' EXIT

"$new" simulate --preset paper --seed 1 -o "$work/paper1.f64" >/dev/null

now() { date +%s.%N; }

# Starts `serve` of binary $1 on a free port in its own data dir; prints the port.
serve() {
  local bin=$1 dir
  dir=$(mktemp -d -p "$work")
  "$bin" serve --port 0 --data-dir "$dir" --log-level warn >"$dir/stdout" 2>"$dir/stderr" &
  for _ in $(seq 200); do
    port=$(grep -ohE '127\.0\.0\.1:[0-9]+' "$dir/stdout" "$dir/stderr" 2>/dev/null | head -1 | cut -d: -f2 || true)
    [ -n "$port" ] && break
    sleep 0.05
  done
  [ -n "$port" ] || { echo "server $bin did not start" >&2; cat "$dir/stderr" >&2; exit 1; }
  echo "$port"
}

pipeline() {
  local bin=$1 t0
  t0=$(now)
  "$bin" analyze "$work/paper1.f64" --rate-hz 100000 >/dev/null || return 1
  echo "$t0 $(now)" | awk '{printf "%.3f", $2 - $1}'
}

upload_job() {
  local port=$1 t0
  t0=$(now)
  curl -sf -o /dev/null -H 'content-type: application/octet-stream' \
    --data-binary @"$work/paper1.f64" \
    "http://127.0.0.1:$port/v1/analyze?rate_hz=100000&name=ab.f64" || return 1
  echo "$t0 $(now)" | awk '{printf "%.3f", $2 - $1}'
}

stream() {
  local bin=$1 port=$2 t0
  t0=$(now)
  "$bin" stream "$work/paper1.f64" --sample-rate-hz 100000 --rate max \
    --model '{"phi":[0.9],"theta":[],"sigma2":1}' \
    --url "ws://127.0.0.1:$port/v1/stream" -o "$work/stream-out.f64" >/dev/null || return 1
  echo "$t0 $(now)" | awk '{printf "%.3f", $2 - $1}'
}

port_old=$(serve "$old")
port_new=$(serve "$new")
results="$work/results"
: >"$results"
for round in $(seq "$rounds"); do
  for side in old new; do
    if [ "$side" = old ]; then bin=$old port=$port_old; else bin=$new port=$port_new; fi
    for figure in pipeline upload+job stream; do
      case $figure in
        pipeline) s=$(pipeline "$bin") || s= ;;
        upload+job) s=$(upload_job "$port") || s= ;;
        stream) s=$(stream "$bin" "$port") || s= ;;
      esac
      [ -n "$s" ] || { echo "$figure failed with $bin" >&2; exit 1; }
      echo "$figure $side $s round $round $(date -u +%H:%M:%S)" | tee -a "$results"
    done
  done
done

median() { sort -n | awk '{a[NR] = $1} END {print (NR % 2) ? a[(NR + 1) / 2] : (a[NR / 2] + a[NR / 2 + 1]) / 2}'; }
echo "figure: old median s, new median s, ratio new/old"
for figure in pipeline upload+job stream; do
  o=$(awk -v f="$figure" '$1 == f && $2 == "old" {print $3}' "$results" | median)
  n=$(awk -v f="$figure" '$1 == f && $2 == "new" {print $3}' "$results" | median)
  echo "$figure: $o, $n, $(awk -v o="$o" -v n="$n" 'BEGIN {printf "%.2f", n / o}')"
done
