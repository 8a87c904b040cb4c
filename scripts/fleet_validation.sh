#!/usr/bin/env bash
# The fleet outcome (docs/VALIDATION.md, "The fleet"): 200 bikes x 30 days at
# nu = 3 from SoC 0.6 (release build, in-process fleetd), with everything on,
# with fleetd's per-bike correction off (SOC_CORRECTION_GAIN=0), with the
# nearby ranking's need bonus off (NEARBY_NEED_BONUS_M=0), with both off, and
# with the conventional assist. Runs one at a time (PAR=1): each run pins its
# event loop to the first core (fleet-sim's fleet/cores.rs), so two side by
# side would share that core; PAR=2 still works, only slower. Prints one JSON
# line per run with the table's figures; reports and plots land in $OUT.
#
#   scripts/fleet_validation.sh                 # all five runs
#   BIKES=20 DAYS=3 OUT=/tmp/v scripts/fleet_validation.sh ems no-correction
set -euo pipefail
cd "$(dirname "$0")/.."

BIKES="${BIKES:-200}"
DAYS="${DAYS:-30}"
SEED="${SEED:-1}"
OUT="${OUT:-target/fleet-validation}"
RUNS=("${@:-ems no-correction no-need-bonus neither conventional}")
read -r -a RUNS <<< "${RUNS[*]}"
PAR="${PAR:-1}"
mkdir -p "$OUT"

cargo build --release -p fleet-sim >&2
BIN=target/release/fleet-sim

flags() {
  case "$1" in
    ems) ;;
    no-correction) echo "--soc-correction-gain 0" ;;
    no-need-bonus) echo "--nearby-need-bonus-m 0" ;;
    neither) echo "--soc-correction-gain 0 --nearby-need-bonus-m 0" ;;
    conventional) echo "--assist conventional" ;;
    *) echo "unknown run $1" >&2; exit 2 ;;
  esac
}

run() {
  local name="$1"
  # shellcheck disable=SC2046
  "$BIN" fleet --bikes "$BIKES" --days "$DAYS" --seed "$SEED" $(flags "$name") \
    --out "$OUT/$name" --json > "$OUT/$name.json"
}

i=0
for name in "${RUNS[@]}"; do
  flags "$name" > /dev/null
  run "$name" &
  i=$((i + 1))
  if [ $((i % PAR)) -eq 0 ]; then wait; fi
done
wait

for name in "${RUNS[@]}"; do
  jq -c --arg run "$name" '{run: $run, rides, lock_reports_applied, rentals_completed,
      rides_per_bike_per_day: (.rides_per_bike_per_day*100|round/100),
      mean_start: .fleet_mean_soc_start, mean_end: (.fleet_mean_soc_end*1000|round/1000),
      soc_min: (.soc_min*1000|round/1000),
      below_5_end: .bikes_below_5pct, ever_below_5: .bikes_ever_below_5pct,
      below_20_end: .bikes_below_20pct, ever_below_20: .bikes_ever_below_20pct,
      final_std: (.final_soc_std*1000|round/1000), final_p5: (.final_soc_p5*1000|round/1000),
      final_p95: (.final_soc_p95*1000|round/1000), errors, server_5xx, wall_s: (.wall_s|round)}' \
    "$OUT/$name.json"
done
