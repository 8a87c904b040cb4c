#!/usr/bin/env bash
# The fleet outcome (docs/VALIDATION.md, "The fleet"): 200 bikes x 30 days at
# nu = 3 from SoC 0.6 (release build, in-process fleetd), with everything on,
# with fleetd's per-bike correction off (SOC_CORRECTION_GAIN=0), with the
# nearby ranking's need bonus off (NEARBY_NEED_BONUS_M=0), with both off, and
# with the conventional assist; `mixed` (not in the default five) is the
# everything-on fleet with 30 % series-hybrid bikes (--series-share 0.3).
# Runs one at a time (PAR=1): each run pins its
# event loop to the first core (fleet-sim's fleet/cores.rs), so two side by
# side would share that core; PAR=2 still works, only slower. Prints one JSON
# line per run with the table's figures; reports and plots land in $OUT.
#
#   scripts/fleet_validation.sh                 # all five runs
#   BIKES=20 DAYS=3 OUT=/tmp/v scripts/fleet_validation.sh ems no-correction
#
# Exits non-zero if any run fails or leaves no report (a bare `wait` and a
# `jq` on an empty file would both have said 0), or names an unknown run.
# The binary is $CARGO_TARGET_DIR's (default target/), or $BIN_DIR/fleet-sim
# if BIN_DIR is set (prebuilt, no build).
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

if [ -n "${BIN_DIR:-}" ]; then
  BIN="$BIN_DIR/fleet-sim"
else
  cargo build --release -p fleet-sim >&2
  BIN="${CARGO_TARGET_DIR:-target}/release/fleet-sim"
fi

flags() {
  case "$1" in
    ems) ;;
    no-correction) echo "--soc-correction-gain 0" ;;
    no-need-bonus) echo "--nearby-need-bonus-m 0" ;;
    neither) echo "--soc-correction-gain 0 --nearby-need-bonus-m 0" ;;
    conventional) echo "--assist conventional" ;;
    mixed) echo "--series-share 0.3" ;;
    *) echo "unknown run $1" >&2; exit 2 ;;
  esac
}

run() {
  local name="$1"
  # shellcheck disable=SC2046
  "$BIN" fleet --bikes "$BIKES" --days "$DAYS" --seed "$SEED" $(flags "$name") \
    --out "$OUT/$name" --json > "$OUT/$name.json"
}

# Unknown names are refused before anything runs (`flags` exits 2).
for name in "${RUNS[@]}"; do flags "$name" > /dev/null; done

# Each run's own exit status: `wait` with no pid is always 0.
failed=0
pids=()
names=()
collect() {
  local k
  for k in "${!pids[@]}"; do
    if ! wait "${pids[$k]}"; then
      echo "run ${names[$k]} failed" >&2
      failed=1
    fi
  done
  pids=()
  names=()
}
for name in "${RUNS[@]}"; do
  run "$name" &
  pids+=("$!")
  names+=("$name")
  if [ "${#pids[@]}" -ge "$PAR" ]; then collect; fi
done
collect

for name in "${RUNS[@]}"; do
  # jq reads an empty file as no input and exits 0: a run that wrote nothing
  # must not pass for one that reported.
  if ! test -s "$OUT/$name.json"; then
    echo "run $name left no report in $OUT/$name.json" >&2
    failed=1
    continue
  fi
  jq -e -c --arg run "$name" '{run: $run, rides, lock_reports_applied, rentals_completed,
      rides_per_bike_per_day: (.rides_per_bike_per_day*100|round/100),
      mean_start: .fleet_mean_soc_start, mean_end: (.fleet_mean_soc_end*1000|round/1000),
      soc_min: (.soc_min*1000|round/1000),
      below_5_end: .bikes_below_5pct, ever_below_5: .bikes_ever_below_5pct,
      below_20_end: .bikes_below_20pct, ever_below_20: .bikes_ever_below_20pct,
      final_std: (.final_soc_std*1000|round/1000), final_p5: (.final_soc_p5*1000|round/1000),
      final_p95: (.final_soc_p95*1000|round/1000), errors, server_5xx, wall_s: (.wall_s|round),
      by_bike_type}' \
    "$OUT/$name.json" || { echo "run $name: unreadable report" >&2; failed=1; }
done
exit "$failed"
