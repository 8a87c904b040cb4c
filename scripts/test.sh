#!/usr/bin/env bash
# The project's test command (README "Quick start", called by .ci/run).
# Installs what the tests need on a fresh machine, then runs every test of
# the workspace against SQLite and the local PostgreSQL.
set -euo pipefail
cd "$(dirname "$0")/.."

# Headless Chromium for the dashboard's browser test (Debian's package).
if ! command -v chromium >/dev/null 2>&1; then
  echo "installing chromium for the browser tests" >&2
  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium) >&2
fi

# The PostgreSQL that storage tests run against (started by the machine; start it if it stopped).
export DATABASE_URL_PG="${DATABASE_URL_PG:-postgres://postgres@127.0.0.1:5432/test}"
if command -v pg_isready >/dev/null 2>&1 && ! pg_isready -q -h 127.0.0.1 -p 5432; then
  pg_ctlcluster --skip-systemctl-redirect "$(ls /etc/postgresql | head -n1)" main start || true
fi
# The storage tests connect to that database and create their own inside it;
# they fail if it is missing, so create it (through the `postgres` maintenance
# database of the same server) on a fresh cluster.
pg_db="${DATABASE_URL_PG##*/}"
pg_db="${pg_db%%\?*}"
pg_admin="${DATABASE_URL_PG%/*}/postgres"
if command -v psql >/dev/null 2>&1 && [[ "$pg_db" =~ ^[A-Za-z_][A-Za-z0-9_]*$ ]]; then
  if [ "$(psql -qtAX "$pg_admin" -c "SELECT 1 FROM pg_database WHERE datname = '$pg_db'" 2>/dev/null)" != 1 ]; then
    echo "creating the PostgreSQL database $pg_db" >&2
    psql -qX "$pg_admin" -c "CREATE DATABASE \"$pg_db\"" >&2 || true
  fi
fi

cargo test --workspace "$@"
