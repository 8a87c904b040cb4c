#!/usr/bin/env bash
# Scale of `fleet-sim fleet` (docs/BENCHMARKS.md, "Fleet simulation"): the
# same 7-day fleet at 100, 200 and 1000 bikes (release build, in-process fleetd
# on SQLite, everything over HTTP on loopback, 10 Hz plant), one run after the
# other. Prints one JSON line per run: bikes, days, rides, wall and run time,
# rides/s, CPU per ride, the loop's wait for the physics workers, and the seconds per bike-day (constant if the
# cost grows linearly with bikes x days).
#
#   scripts/fleet_scale.sh                     # 100 200 1000 bikes x 7 days
#   DAYS=3 THREADS=1 scripts/fleet_scale.sh 50 100
#
# The JSON reports are kept in $OUT (default: a temporary directory).
set -euo pipefail
cd "$(dirname "$0")/.."

DAYS="${DAYS:-7}"
SEED="${SEED:-1}"
THREADS="${THREADS:-}"
SIZES=("${@:-100 200 1000}")
read -r -a SIZES <<< "${SIZES[*]}"
OUT="${OUT:-$(mktemp -d)}"
mkdir -p "$OUT"

cargo build --release -p fleet-sim >&2
BIN=target/release/fleet-sim
extra=()
[ -n "$THREADS" ] && extra=(--threads "$THREADS")

for bikes in "${SIZES[@]}"; do
  f="$OUT/scale-${bikes}x${DAYS}.json"
  # CPU time (user + sys) is the steadier figure on a shared machine.
  TIMEFORMAT='%U %S'
  { time "$BIN" fleet --bikes "$bikes" --days "$DAYS" --seed "$SEED" "${extra[@]}" --json \
      > "$f" 2> "$OUT/log-${bikes}"; } 2> "$OUT/time-${bikes}"
  read -r user_s sys_s < "$OUT/time-${bikes}"
  jq -c --argjson user "$user_s" --argjson sys "$sys_s" \
     '{bikes, days, threads, rides, wall_s: (.wall_s*10|round/10), run_s: (.run_s*10|round/10),
          cpu_ms_per_ride: (($user + $sys)*1000/.rides*10|round/10),
          physics_wait_s: (.physics_wait_s*10|round/10),
          setup_s: (.setup_s*10|round/10), rides_per_s: (.rides_per_second|round),
          run_ms_per_bike_day: (.run_s*1000/(.bikes*.days)*10|round/10),
          lock_reports_applied, errors, server_5xx}' "$f"
done
echo "reports in $OUT" >&2
