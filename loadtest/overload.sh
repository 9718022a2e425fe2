#!/usr/bin/env bash
# Overload scenario of `clearance serve` on 127.0.0.1: batch-100 model queries against the
# paper's environment at 16, 300 and 2000 keep-alive connections, closed loop (a 503 is
# answered by the next request at once, the worst case). Reports the goodput (2xx answers per
# second), p50 and p99 of the successful answers and the share of 503s, as a markdown table.
#
# The load generator is `clearance-bench overload` (it keeps the latency of the successes
# apart from the 503s, which wrk cannot).
#
# SLOW_BODIES=0,300 repeats the runs beside that many connections that send their body one byte
# every two seconds (the slow-body attack), to compare the clients' goodput with and without.
#
# Usage: loadtest/overload.sh     (env: SECONDS_PER_RUN=10 CONNECTIONS=16,300,2000 BATCH=100
#                                       SLOW_BODIES=0 SERVER_FLAGS="--concurrency-limit 16"
#                                       SKIP_BUILD=1)
set -euo pipefail

cd "$(dirname "$0")/.."
SECONDS_PER_RUN=${SECONDS_PER_RUN:-10}
CONNECTIONS=${CONNECTIONS:-16,300,2000}
BATCH=${BATCH:-100}
SLOW_BODIES=${SLOW_BODIES:-0}
SERVER_FLAGS=${SERVER_FLAGS:-}
HOST=127.0.0.1
# 2000 client sockets and as many on the server
ulimit -n 16384 2>/dev/null || ulimit -n "$(ulimit -Hn)"

if [[ -z "${SKIP_BUILD:-}" ]]; then
  cargo build --release --bin clearance --bin clearance-bench >&2
fi
TARGET=$(cargo metadata --format-version 1 --no-deps 2>/dev/null \
  | sed -n 's/.*"target_directory":"\([^"]*\)".*/\1/p')
BIN=${BIN:-$TARGET/release/clearance}
BENCH=${BENCH:-$TARGET/release/clearance-bench}

PORT=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
WORK=$(mktemp -d /tmp/clearance-overload.XXXXXX)
SERVER_PID=""
cleanup() {
  if [[ -n "$SERVER_PID" ]] && kill -0 "$SERVER_PID" 2>/dev/null; then
    kill -TERM "$SERVER_PID"
    wait "$SERVER_PID" 2>/dev/null || true
  fi
  rm -rf "$WORK"
}
trap cleanup EXIT

# shellcheck disable=SC2086
RUST_LOG=warn "$BIN" serve --listen "$HOST:$PORT" --data-dir "$WORK/data" $SERVER_FLAGS \
  >"$WORK/server.log" 2>&1 &
SERVER_PID=$!
URL="http://$HOST:$PORT"
for _ in $(seq 1 100); do
  curl -fs "$URL/healthz" >/dev/null 2>&1 && break
  kill -0 "$SERVER_PID" 2>/dev/null || { cat "$WORK/server.log" >&2; exit 1; }
  sleep 0.1
done

code=$(curl -s -o "$WORK/put.out" -w '%{http_code}' -X PUT -H 'Content-Type: application/json' \
  --data-binary @examples/paper_environment.json "$URL/v1/environments/paper")
[[ "$code" == 200 || "$code" == 201 ]] || { echo "PUT -> $code: $(cat "$WORK/put.out")" >&2; exit 1; }

awk -v n="$BATCH" 'BEGIN { srand(42); pi = 3.141592653589793;
  printf "{\"mode\": \"model\", \"configurations\": [";
  for (i = 0; i < n; i++) { if (i) printf ", "; printf "[";
    for (j = 0; j < 7; j++) { if (j) printf ", "; printf "%.6f", (2 * rand() - 1) * pi } printf "]" }
  printf "]}\n" }' >"$WORK/body.json"

echo
echo "### Overload: batch-$BATCH model queries on $HOST ($(nproc) cores, $(lscpu | sed -n 's/^Model name: *//p'), $(date -u '+%Y-%m-%d %H:%M') UTC)"
echo
echo "Closed loop, ${SECONDS_PER_RUN} s per row, server flags: ${SERVER_FLAGS:-defaults}."
echo
"$BENCH" overload --address "$HOST:$PORT" --path /v1/environments/paper/query \
  --body "$WORK/body.json" --connections "$CONNECTIONS" --slow-bodies "$SLOW_BODIES" --seconds "$SECONDS_PER_RUN"
