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

cargo test --workspace "$@"
