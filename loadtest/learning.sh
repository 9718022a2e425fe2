#!/usr/bin/env bash
# Does learning from the sensor slow queries down? Hybrid queries of fresh uniform
# configurations (every request takes sensor readings) against two copies of the paper's
# environment, one with "learn_from_oracle": true (its readings appended in the background, one
# write per learn_interval_ms) and one without, measured side by side with wrk, interleaved
# (fixed, learning, fixed, learning). Prints a markdown table with p50/p90/p99 and the samples
# each environment ended with; stops the server at the end.
#
# Usage: loadtest/learning.sh   (env: DURATION=10s CONCURRENCY=8 BATCH=16 LATENCY_MS=2
#                                     INTERVAL_MS=1000 PORT=<free> SKIP_BUILD=1 BIN=...)
set -euo pipefail

cd "$(dirname "$0")/.."
DURATION=${DURATION:-10s}
CONCURRENCY=${CONCURRENCY:-8}
BATCH=${BATCH:-16}
LATENCY_MS=${LATENCY_MS:-2}
INTERVAL_MS=${INTERVAL_MS:-1000}
HOST=127.0.0.1

if ! command -v wrk >/dev/null; then
  echo "installing wrk (Debian package)..." >&2
  apt-get update -qq && apt-get install -y -qq wrk >/dev/null
fi
if [[ -z "${SKIP_BUILD:-}" ]]; then
  cargo build --release --bin clearance >&2
fi
BIN=${BIN:-$(cargo metadata --format-version 1 --no-deps 2>/dev/null \
  | sed -n 's/.*"target_directory":"\([^"]*\)".*/\1/p')/release/clearance}
[[ -x "$BIN" ]] || BIN=target/release/clearance
if [[ -z "${PORT:-}" ]]; then
  PORT=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
fi
WORK=$(mktemp -d /tmp/clearance-learning-load.XXXXXX)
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
  sleep 0.1
done
curl -fs "$URL/healthz" >/dev/null || { cat "$WORK/server.log" >&2; exit 1; }

python3 - "$WORK" "$LATENCY_MS" "$INTERVAL_MS" <<'PY'
import json, sys
work, latency, interval = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
spec = json.load(open("examples/paper_environment.json"))
spec["oracle"]["latency_ms"] = latency
for learn in (False, True):
    s = json.loads(json.dumps(spec))
    s["model"]["learn_from_oracle"] = learn
    s["model"]["learn_interval_ms"] = interval
    json.dump(s, open(f"{work}/{'learning' if learn else 'fixed'}.json", "w"))
PY
for env in fixed learning; do
  code=$(curl -s -o "$WORK/put.out" -w '%{http_code}' -X PUT -H 'Content-Type: application/json' \
    --data-binary "@$WORK/$env.json" "$URL/v1/environments/paper-$env")
  [[ "$code" == 201 ]] || { echo "PUT paper-$env -> $code: $(cat "$WORK/put.out")" >&2; exit 1; }
done

run() { # run ENV
  local out
  out=$(BATCH="$BATCH" TARGET_PATH="/v1/environments/paper-$1/query" \
    wrk -t 2 -c "$CONCURRENCY" -d "$DURATION" --timeout 30s -s loadtest/hybrid_random.lua "$URL" 2>&1 \
    | grep '^RESULT' || true)
  [[ -n "$out" ]] || { printf '| %s | failed | | | | | |\n' "$1"; return; }
  eval "${out#RESULT }"   # requests= seconds= p50_ms= p90_ms= p99_ms= errors=
  local samples
  samples=$(curl -fs "$URL/v1/environments/paper-$1" | python3 -c \
    'import json,sys; s=json.load(sys.stdin); print(s["samples"], s["samples_from_queries"], s["model_version"])')
  printf '| %s | %.0f | %.2f | %.2f | %.2f | %d | %s |\n' "$1" "$(echo "$requests / $seconds" | bc -l)" \
    "$p50_ms" "$p90_ms" "$p99_ms" "$errors" "$samples"
}

echo
echo "### Learning under load: hybrid queries on $HOST ($(nproc) cores, $(lscpu | sed -n 's/^Model name: *//p'), $(date -u '+%Y-%m-%d %H:%M') UTC)"
echo
echo "wrk -t 2 -c $CONCURRENCY, $DURATION per run, batch $BATCH fresh uniform configurations per request, threshold 0.2, sensor latency $LATENCY_MS ms per call, learn_interval_ms $INTERVAL_MS."
echo
echo "| environment | requests/s | p50 (ms) | p90 (ms) | p99 (ms) | errors | samples, learned, version at the end |"
echo "|---|---|---|---|---|---|---|"
for _ in 1 2; do
  run fixed
  run learning
done
