#!/usr/bin/env bash
# Load test of `clearance serve` on 127.0.0.1 with wrk.
#
# Builds the release binary, starts the server with a temporary data directory, creates the
# paper's environment (examples/paper_environment.json, or a generated equivalent) and a copy of
# it whose simulated oracle takes LATENCY_MS per call, then measures throughput and p50/p90/p99
# latency of POST /v1/environments/{name}/query for batches of 1, 64 and 1024 configurations at
# concurrency 1, 8 and 64 (mode "model"), and the hybrid mode against the slow oracle. Every
# cell runs DURATION (default 5s). Prints a markdown table; stops the server at the end.
#
# Usage: loadtest/run.sh            (env: DURATION=5s LATENCY_MS=5 PORT=<free> BATCHES="1 64 1024"
#                                          CONCURRENCY="1 8 64" SKIP_BUILD=1)
set -euo pipefail

cd "$(dirname "$0")/.."
DURATION=${DURATION:-5s}
LATENCY_MS=${LATENCY_MS:-5}
BATCHES=${BATCHES:-"1 64 1024"}
CONCURRENCY=${CONCURRENCY:-"1 8 64"}
HOST=127.0.0.1

if ! command -v wrk >/dev/null; then
  echo "installing wrk (Debian package)..." >&2
  apt-get update -qq && apt-get install -y -qq wrk >/dev/null
fi
command -v curl >/dev/null || { apt-get update -qq && apt-get install -y -qq curl >/dev/null; }

if [[ -z "${SKIP_BUILD:-}" ]]; then
  cargo build --release --bin clearance >&2
fi
BIN=${BIN:-$(cargo metadata --format-version 1 --no-deps 2>/dev/null \
  | sed -n 's/.*"target_directory":"\([^"]*\)".*/\1/p')/release/clearance}
[[ -x "$BIN" ]] || BIN=target/release/clearance

if [[ -z "${PORT:-}" ]]; then
  PORT=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])' 2>/dev/null || echo 18080)
fi
WORK=$(mktemp -d /tmp/clearance-loadtest.XXXXXX)
SERVER_PID=""
cleanup() {
  if [[ -n "$SERVER_PID" ]] && kill -0 "$SERVER_PID" 2>/dev/null; then
    kill -TERM "$SERVER_PID"
    wait "$SERVER_PID" 2>/dev/null || true
  fi
  rm -rf "$WORK"
}
trap cleanup EXIT

"$BIN" serve --listen "$HOST:$PORT" --data-dir "$WORK/data" >"$WORK/server.log" 2>&1 &
SERVER_PID=$!
URL="http://$HOST:$PORT"
for _ in $(seq 1 100); do
  curl -fs "$URL/healthz" >/dev/null 2>&1 && break
  kill -0 "$SERVER_PID" 2>/dev/null || { cat "$WORK/server.log" >&2; exit 1; }
  sleep 0.1
done
curl -fs "$URL/healthz" >/dev/null || { echo "server did not start" >&2; exit 1; }

# the paper's environment: 7 unit links of width 0.2, one hexagon, eta 0.05, 500 samples
SPEC=examples/paper_environment.json
if [[ ! -f "$SPEC" ]]; then
  SPEC="$WORK/paper_environment.json"
  LINK='{"length": 1.0, "width": 0.2}'
  cat >"$SPEC" <<JSON
{"robot": {"links": [$LINK, $LINK, $LINK, $LINK, $LINK, $LINK, $LINK]},
 "obstacles": [{"polygon": [[4.3, 1.0], [3.9, 1.6928], [3.1, 1.6928], [2.7, 1.0], [3.1, 0.3072], [3.9, 0.3072]]}],
 "oracle": {"kind": "simulated", "noise_std": 0.05, "seed": 1},
 "model": {"kernel": "fk", "hyperparameters": null, "max_samples": 5000},
 "training": {"samples": 500, "seed": 7}}
JSON
fi
sed "s/\"seed\": 1}/\"seed\": 1, \"latency_ms\": $LATENCY_MS}/" "$SPEC" >"$WORK/slow_environment.json"
grep -q latency_ms "$WORK/slow_environment.json" || { echo "could not add latency_ms to $SPEC" >&2; exit 1; }

put() {
  local code
  code=$(curl -s -o "$WORK/put.out" -w '%{http_code}' -X PUT -H 'Content-Type: application/json' \
    --data-binary "@$2" "$URL/v1/environments/$1")
  [[ "$code" == 200 || "$code" == 201 ]] || { echo "PUT $1 -> $code: $(cat "$WORK/put.out")" >&2; exit 1; }
}
echo "creating environments (fits the model)..." >&2
put paper "$SPEC"
put paper-slow "$WORK/slow_environment.json"

# request bodies: uniform configurations in [-pi, pi]^7 (seeded awk)
body() { # body BATCH MODE FILE
  awk -v n="$1" -v mode="$2" 'BEGIN { srand(42 + n); pi = 3.141592653589793;
    printf "{\"mode\": \"%s\", \"configurations\": [", mode;
    for (i = 0; i < n; i++) { if (i) printf ", "; printf "[";
      for (j = 0; j < 7; j++) { if (j) printf ", "; printf "%.6f", (2 * rand() - 1) * pi } printf "]" }
    printf "]}\n" }' >"$3"
}
# check one answer before measuring
body 3 model "$WORK/check.json"
curl -fs -X POST -H 'Content-Type: application/json' --data-binary "@$WORK/check.json" \
  "$URL/v1/environments/paper/query" | grep -q '"distance"' || { echo "query check failed" >&2; exit 1; }

run_cell() { # run_cell ENV MODE BATCH CONCURRENCY
  local file="$WORK/body_$2_$3.json"
  [[ -f "$file" ]] || body "$3" "$2" "$file"
  local threads=$(( $4 < 2 ? $4 : 2 ))
  local out
  out=$(BODY="$file" TARGET_PATH="/v1/environments/$1/query" \
    wrk -t "$threads" -c "$4" -d "$DURATION" --timeout 30s -s loadtest/query.lua "$URL" 2>&1 \
    | grep '^RESULT' || true)
  if [[ -z "$out" ]]; then
    printf '| %s | %s | %s | failed | | | | | |\n' "$2" "$3" "$4"; return
  fi
  eval "${out#RESULT }"   # requests= seconds= p50_ms= p90_ms= p99_ms= errors=
  awk -v mode="$2" -v b="$3" -v c="$4" -v r="$requests" -v s="$seconds" -v p50="$p50_ms" \
      -v p90="$p90_ms" -v p99="$p99_ms" -v e="$errors" 'BEGIN {
    printf "| %s | %d | %d | %.0f | %.0f | %.2f | %.2f | %.2f | %d |\n", mode, b, c, r / s, r * b / s, p50, p90, p99, e }'
}

echo
echo "### Load test: POST /v1/environments/{name}/query on $HOST ($(nproc) cores, $(lscpu | sed -n 's/^Model name: *//p'), $(date -u '+%Y-%m-%d %H:%M') UTC)"
echo
echo "wrk, $DURATION per cell, keep-alive connections; hybrid: oracle latency ${LATENCY_MS} ms per call."
echo
echo "| mode | batch | concurrency | requests/s | configurations/s | p50 (ms) | p90 (ms) | p99 (ms) | errors |"
echo "|---|---|---|---|---|---|---|---|---|"
for b in $BATCHES; do
  for c in $CONCURRENCY; do
    run_cell paper model "$b" "$c"
  done
done
for b in 1 64; do
  for c in 1 8; do
    run_cell paper-slow hybrid "$b" "$c"
  done
done
