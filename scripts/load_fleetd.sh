#!/usr/bin/env bash
# Load test of fleetd (docs/BENCHMARKS.md, "fleetd"): for SQLite and PostgreSQL,
# start a fresh fleetd, then drive the lock path (distinct pre-seeded active
# rentals: every request is the real closing transaction with the profile EMA)
# and the reservation path (distinct free bikes and riders), at concurrency 32
# for 20 s each. Prints one JSON line per run: req/s, p50, p99, errors.
#
#   scripts/load_fleetd.sh                 # both backends, release build
#   PROFILE=dev DURATION=5 scripts/load_fleetd.sh sqlite
#   BIN_DIR=/tmp/fleetd-base scripts/load_fleetd.sh   # prebuilt fleetd + load (before/after runs)
#   MODES=fleet BIKES=1000 COMPLETED=20000 scripts/load_fleetd.sh
#       # fleet scale: stats aggregate and nearby query times, nearby req/s
#   MODES=gbfs BIKES=1000 scripts/load_fleetd.sh sqlite
#       # the public GBFS vehicle_status feed (GBFS_CACHE_S=0: without its cache)
#
# Traffic stays on 127.0.0.1; every run is bounded in time and requests.
set -euo pipefail
cd "$(dirname "$0")/.."

PROFILE="${PROFILE:-release}"
DURATION="${DURATION:-20}"
CONCURRENCY="${CONCURRENCY:-32}"
SLOTS="${SLOTS:-60000}"
PORT="${PORT:-18080}"
MODES="${MODES:-lock reserve}"
BIKES="${BIKES:-1000}"
COMPLETED="${COMPLETED:-20000}"
PG_ADMIN="${DATABASE_URL_PG:-postgres://postgres@127.0.0.1:5432/test}"
BACKENDS=("${@:-sqlite postgres}")
read -r -a BACKENDS <<< "${BACKENDS[*]}"

if [ -n "${BIN_DIR:-}" ]; then
  BIN="$BIN_DIR/fleetd"
  LOAD="$BIN_DIR/load"
else
  cargo build --profile "$PROFILE" -p fleetd --bin fleetd --example load >&2
  dir="$PROFILE"; [ "$PROFILE" = dev ] && dir=debug
  # Cargo builds into CARGO_TARGET_DIR when it is set (a build directory of
  # one's own beside other builds): the binaries are there, not in ./target.
  target="${CARGO_TARGET_DIR:-target}"
  BIN="$target/$dir/fleetd"
  LOAD="$target/$dir/examples/load"
fi
TMP="$(mktemp -d)"
# The PostgreSQL database of the run, once created (dropped on exit, however
# the script ends: a failed run under `set -e` used to leave it behind).
PG_DB=""
cleanup() {
  # Stop a fleetd left running if the script is cut short (a closed pipe, Ctrl-C).
  jobs -p | xargs -r kill 2>/dev/null || true
  wait 2>/dev/null || true
  if [ -n "$PG_DB" ]; then
    psql -q "$PG_ADMIN" -c "DROP DATABASE IF EXISTS $PG_DB WITH (FORCE)" || true
  fi
  rm -rf "$TMP"
}
trap cleanup EXIT

# Whether something listens on 127.0.0.1:$1 (bash's /dev/tcp: no extra tool).
port_taken() {
  (exec 3<>"/dev/tcp/127.0.0.1/$1") 2>/dev/null
}

run() {
  local backend="$1" url="$2"
  # A server already on the port would answer /readyz in place of ours, and
  # ours, failing to bind, might not have exited yet when it is checked below.
  if port_taken "$PORT"; then
    echo "port $PORT is taken: stop what listens there or set PORT" >&2
    exit 1
  fi
  DATABASE_URL="$url" "$BIN" migrate
  DATABASE_URL="$url" BIND="127.0.0.1:$PORT" LOG_FORMAT=json RUST_LOG=warn "$BIN" serve 2>"$TMP/fleetd.log" &
  local pid=$!
  for _ in $(seq 1 100); do
    curl -fsS "http://127.0.0.1:$PORT/readyz" >/dev/null 2>&1 && break
    sleep 0.1
  done
  # Another server on the port would answer /readyz in its place.
  kill -0 "$pid" 2>/dev/null || { echo "fleetd did not start (port $PORT taken?):" >&2; cat "$TMP/fleetd.log" >&2; exit 1; }
  for mode in $MODES; do
    echo "== $backend $mode: concurrency $CONCURRENCY, ${DURATION} s" >&2
    "$LOAD" --url "http://127.0.0.1:$PORT" --database-url "$url" --mode "$mode" \
      --concurrency "$CONCURRENCY" --duration-s "$DURATION" --slots "$SLOTS" \
      --bikes "$BIKES" --completed "$COMPLETED" \
      | sed "s/^{/{\"backend\":\"$backend\",/"
  done
  kill -TERM "$pid"
  wait "$pid" || true
}

for b in "${BACKENDS[@]}"; do
  case "$b" in
    sqlite) run sqlite "sqlite://$TMP/load.db" ;;
    postgres)
      db="fleetd_load_$$"
      psql -q "$PG_ADMIN" -c "CREATE DATABASE $db"
      PG_DB="$db"
      run postgres "${PG_ADMIN%/*}/$db"
      psql -q "$PG_ADMIN" -c "DROP DATABASE $db WITH (FORCE)"
      PG_DB=""
      ;;
    *) echo "unknown backend $b (sqlite or postgres)" >&2; exit 2 ;;
  esac
done
