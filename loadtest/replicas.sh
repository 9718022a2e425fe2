#!/usr/bin/env bash
# Replicas on PostgreSQL, measured: starts a throwaway PostgreSQL cluster (initdb in a temporary
# directory, 127.0.0.1 on a free port; as root the server runs as the `postgres` user of the
# Debian package), runs `clearance-bench replicas` against a fresh database on it (two replicas
# on the database and one on the embedded SQLite store: propagation of uploads, query
# throughput side by side), then stops and removes the cluster.
#
# With `--soak-seconds S` it also runs the soak: uploads to random replicas of three while
# replicas are SIGKILLed and started again, the database restarted once half way (by pg_ctl
# restart; the script passes that command as --restart-db).
#
# Usage: loadtest/replicas.sh [clearance-bench replicas flags, e.g. --soak-seconds 60]
#   env: BENCH=path/to/clearance-bench (default: built with `cargo build --release`),
#        CLEARANCE_PG_BIN=dir of initdb/pg_ctl (default: newest /usr/lib/postgresql/*/bin)
set -euo pipefail
cd "$(dirname "$0")/.."

PG_BIN=${CLEARANCE_PG_BIN:-$(ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V | tail -1)}
[[ -x "$PG_BIN/initdb" ]] || { echo "no PostgreSQL server binaries (apt-get install postgresql)" >&2; exit 1; }
if [[ -z "${BENCH:-}" ]]; then
  cargo build --release -p clearance-bench >&2
  BENCH=$(cargo metadata --format-version 1 --no-deps | sed -n 's/.*"target_directory":"\([^"]*\)".*/\1/p')/release/clearance-bench
fi

WORK=$(mktemp -d /tmp/clearance-pg-bench.XXXXXX)
as_pg=()
if [[ $(id -u) -eq 0 ]]; then
  chown postgres:postgres "$WORK"
  as_pg=(runuser -u postgres --)
fi
PORT=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
cleanup() {
  "${as_pg[@]}" "$PG_BIN/pg_ctl" -D "$WORK/data" -m fast -w stop >/dev/null 2>&1 || true
  rm -rf "$WORK"
}
trap cleanup EXIT
"${as_pg[@]}" "$PG_BIN/initdb" -D "$WORK/data" -A trust -U clearance -E UTF8 >/dev/null
# durable commits as in production (fsync and synchronous_commit on, the defaults)
"${as_pg[@]}" "$PG_BIN/pg_ctl" -D "$WORK/data" -l "$WORK/server.log" -w \
  -o "-p $PORT -k $WORK -c listen_addresses=127.0.0.1" start >/dev/null
"$PG_BIN/createdb" -h 127.0.0.1 -p "$PORT" -U clearance bench
echo "PostgreSQL $("$PG_BIN/postgres" --version | awk '{print $3}') on 127.0.0.1:$PORT; $(nproc) cores" >&2
restart_db="${as_pg[*]} $PG_BIN/pg_ctl -D $WORK/data -l $WORK/server.log -m fast -w restart >/dev/null"
"$BENCH" replicas --store "postgres://clearance@127.0.0.1:$PORT/bench" --restart-db "$restart_db" "$@"
