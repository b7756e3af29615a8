#!/usr/bin/env bash
# Jobs per minute with 1, 2 and 4 replicas on one PostgreSQL database and one shared data
# directory, beside one single-process server on SQLite (BENCHMARKS.md, docs/service.md
# "Several replicas").
#
#   DRIFTLAB_BIN=target/release/driftlab scripts/bench-replicas.sh
#
# Each PostgreSQL configuration gets a fresh schema of the database at
# DRIFTLAB_BENCH_POSTGRES_URL (default postgres://postgres@127.0.0.1:5432/test), dropped
# afterwards, and fresh `driftlab serve` processes with their default worker count (one per
# core: 4 replicas oversubscribe the cores 4 times, so on a small machine the figure is the
# cost of sharing, not a speed-up). One trace of SAMPLES samples is uploaded; JOBS jobs are
# submitted at once, spread round robin over the replicas; the clock runs from the first
# submission until the job list shows every job done. Rounds alternate the configurations, so
# a change of the host's speed hits all of them alike. Needs curl, jq and psql. Prints
# figures only.
set -euo pipefail

BIN=${DRIFTLAB_BIN:-target/release/driftlab}
PG=${DRIFTLAB_BENCH_POSTGRES_URL:-postgres://postgres@127.0.0.1:5432/test}
JOBS=${JOBS:-60}
SAMPLES=${SAMPLES:-100000}
ROUNDS=${ROUNDS:-2}
work=$(mktemp -d)
pids=()
cleanup() {
    for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
    rm -rf "$work"
}
trap cleanup EXIT

"$BIN" simulate --preset bead --samples "$SAMPLES" --seed 3 -o "$work/trace.f64" >/dev/null

# Starts `driftlab serve` on DIR with ARGS...; appends its base URL to `bases` (not in a
# subshell, so that its pid stays known here).
start() {
    local dir=$1 out
    shift
    out=$(mktemp -p "$work")
    "$BIN" serve --port 0 --log-level warn --data-dir "$dir" "$@" >"$out" 2>/dev/null &
    pids+=($!)
    for _ in $(seq 200); do
        if grep -q "listening on" "$out"; then
            bases+=("$(sed -n 's/.*listening on //p' "$out" | head -1)")
            return
        fi
        sleep 0.05
    done
    echo "driftlab did not start" >&2
    exit 1
}

stop_all() {
    for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
    for p in "${pids[@]}"; do wait "$p" 2>/dev/null || true; done
    pids=()
}

# Runs the jobs over the given base URLs; prints jobs per minute.
run() {
    local bases=("$@") trace t0 t1 i
    trace=$(curl -sf -H 'content-type: application/octet-stream' --data-binary "@$work/trace.f64" \
        "${bases[0]}/v1/traces?rate_hz=100000" | jq -r .id)
    t0=$(date +%s.%N)
    for i in $(seq 0 $((JOBS - 1))); do
        curl -sf -o /dev/null -H 'content-type: application/json' \
            -d "{\"trace_id\":\"$trace\"}" "${bases[$((i % ${#bases[@]}))]}/v1/jobs" \
            || echo "$i" >>"$work/refused" &
    done
    wait
    if [ -s "$work/refused" ]; then
        echo "job submissions refused: $(wc -l <"$work/refused")" >&2
        exit 1
    fi
    until [ "$(curl -sf "${bases[0]}/v1/jobs?status=done&limit=100" | jq '.items | length')" -ge "$JOBS" ]; do
        sleep 0.05
    done
    t1=$(date +%s.%N)
    awk -v n="$JOBS" -v a="$t0" -v b="$t1" 'BEGIN { printf "%.1f", n / (b - a) * 60 }'
}

echo "$JOBS jobs of $SAMPLES samples each, submitted at once; $(nproc) cores; default workers per process"
for round in $(seq "$ROUNDS"); do
    for replicas in 0 1 2 4; do
        dir=$(mktemp -d -p "$work")
        bases=()
        if [ "$replicas" = 0 ]; then
            start "$dir"
            label="SQLite, 1 process"
        else
            schema="driftlab_bench_$(date +%s%N)"
            psql "$PG" -qc "CREATE SCHEMA $schema"
            sep='?'; case $PG in *\?*) sep='&' ;; esac
            url="$PG${sep}options[search_path]=$schema"
            for _ in $(seq "$replicas"); do
                start "$dir" --database-url "$url"
            done
            label="PostgreSQL, $replicas replica(s)"
        fi
        figure=$(run "${bases[@]}")
        stop_all
        [ "$replicas" = 0 ] || psql "$PG" -qc "SET client_min_messages = warning; DROP SCHEMA $schema CASCADE"
        printf 'round %s: %-28s %8s jobs/min (load %s)\n' "$round" "$label" "$figure" \
            "$(cut -d' ' -f1 /proc/loadavg)"
    done
done
