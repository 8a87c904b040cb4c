#!/usr/bin/env bash
# The EMS experiments of docs/VALIDATION.md ("EMS"), seed 1, release build: the
# single ride, profiling (with and without), the steep trip, effort, 30 days (3
# rides a day and Poisson), and the two studies of what limits the targets:
# the SoC error at lock against loop speed and bounds on u, and effort against
# the fleet goal. Each run writes its JSON to $OUT/NAME.json and its plots to
# $OUT (docs/ems for the committed plots). Runs PAR at a time (default 2, one
# per core); the simulations are deterministic, so PAR changes only the wall time.
#
#   scripts/ems_validation.sh                  # everything (about 12 min on 2 cores)
#   OUT=/tmp/e scripts/ems_validation.sh main  # only the experiments, not the studies
set -euo pipefail
cd "$(dirname "$0")/.."

OUT="${OUT:-target/ems-validation}"
PLOTS="${PLOTS:-docs/ems}"
PAR="${PAR:-2}"
WHAT="${1:-all}"
mkdir -p "$OUT" "$PLOTS"

cargo build --release -p fleet-sim >&2
BIN=target/release/fleet-sim

# The authority study's bounds on u ([u1, u2, u3, u4 m/s]): the comfort bounds
# (ControlBounds::default) widened on the charging side (u1 up to 5, starts and
# climbs helped down to 20 % and 0 %, cruise regeneration down to 5 km/h), and on
# both sides (cruise assistance down to u1 = -3).
WIDE='{"lower":[-1,0.2,0,1.3888888888888888],"upper":[5,1.5,0.6,5.555555555555555]}'
BOTH='{"lower":[-3,0.2,0,1.3888888888888888],"upper":[5,1.5,0.6,5.555555555555555]}'

jobs_list=()
add() { jobs_list+=("$*"); }

if [ "$WHAT" = all ] || [ "$WHAT" = main ]; then
  add ride ride --assist ems --rider fit --seed 1 --json --out "$PLOTS"
  add rentals rentals --rentals 14 --riders-per-type 30 --seed 1 --json --out "$PLOTS"
  add rentals-no-profiling rentals --rentals 14 --riders-per-type 30 --seed 1 --no-profiling --json
  add steep steep --seed 1 --json --out "$PLOTS"
  add effort effort --trips 200 --seed 1 --json --out "$PLOTS"
  add days days --days 30 --rides-per-day 3 --soc-start 0.6 --seed 1 --json --out "$PLOTS"
  add days-poisson days --days 30 --rides-per-day 3 --soc-start 0.6 --seed 1 --poisson --json --out "$PLOTS"
fi
if [ "$WHAT" = all ] || [ "$WHAT" = studies ]; then
  for s in 1 4 16; do
    add "speed-$s" rentals --rentals 11 --riders-per-type 30 --seed 1 --loop-speed "$s" --json
    add "speed-$s-wide" rentals --rentals 11 --riders-per-type 30 --seed 1 --loop-speed "$s" --bounds "$WIDE" --json
    add "speed-$s-both" rentals --rentals 11 --riders-per-type 30 --seed 1 --loop-speed "$s" --bounds "$BOTH" --json
  done
  for w in 0 0.05 0.1 0.2 0.3 0.42; do
    add "goal-idle-$w" effort --trips 200 --seed 1 --idle-load-w "$w" --json
  done
fi

i=0
for job in "${jobs_list[@]}"; do
  read -r name args <<< "$job"
  # Word splitting is the point: no argument holds a space (the JSON neither).
  # shellcheck disable=SC2086
  "$BIN" $args > "$OUT/$name.json" 2> "$OUT/$name.log" &
  i=$((i + 1))
  if [ $((i % PAR)) -eq 0 ]; then wait; fi
done
wait
echo "results in $OUT" >&2
