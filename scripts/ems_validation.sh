#!/usr/bin/env bash
# The EMS experiments of docs/VALIDATION.md ("EMS"), seed 1, release build: the
# single ride, profiling (with and without), the steep trip, effort, 30 days (3
# rides a day and Poisson), the series-hybrid bike on tracks T1-T4 (series
# paper, Tables 3-7; T3 with both SoC references, Tables 5-6), and the two studies of what limits the targets:
# the SoC error at lock against loop speed and bounds on u, and effort against
# the fleet goal. Each run writes its JSON to $OUT/NAME.json and its plots to
# $OUT (docs/ems for the committed plots). Runs PAR at a time (default 2, one
# per core); the simulations are deterministic, so PAR changes only the wall time.
#
#   scripts/ems_validation.sh                  # everything (about 12 min on 2 cores)
#   OUT=/tmp/e scripts/ems_validation.sh main  # only the experiments, not the studies
#   scripts/ems_validation.sh studies|design   # only the two studies / the curve design study
#
# Exits non-zero if any experiment fails or leaves no JSON (each job's own
# status is waited for: a bare `wait` is always 0), or if the argument is not
# one of all, main, studies, design (it used to run nothing and pass). The
# binary is $CARGO_TARGET_DIR's (default target/), or $BIN_DIR/fleet-sim if
# BIN_DIR is set (prebuilt, no build).
set -euo pipefail
cd "$(dirname "$0")/.."

OUT="${OUT:-target/ems-validation}"
PLOTS="${PLOTS:-docs/ems}"
PAR="${PAR:-2}"
WHAT="${1:-all}"
case "$WHAT" in
  all|main|studies|design) ;;
  *) echo "unknown selection '$WHAT' (all, main, studies or design)" >&2; exit 2 ;;
esac
[ "$#" -le 1 ] || { echo "one selection at most, got: $*" >&2; exit 2; }
mkdir -p "$OUT" "$PLOTS"

if [ -n "${BIN_DIR:-}" ]; then
  BIN="$BIN_DIR/fleet-sim"
else
  cargo build --release -p fleet-sim >&2
  BIN="${CARGO_TARGET_DIR:-target}/release/fleet-sim"
fi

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
  # The series bike's plots and CSVs (1 s samples, megabytes on T3) go to $OUT/series, not $PLOTS.
  add series-T1 series --track T1 --seed 1 --elevation both --json --out "$OUT/series"
  add series-T2 series --track T2 --seed 1 --json --out "$OUT/series"
  add series-T3 series --track T3 --seed 1 --elevation both --json --out "$OUT/series"
  add series-T4 series --track T4 --seed 1 --json --out "$OUT/series"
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

U1POS='{"lower":[0,0.5,0.2,2.2222222222222223],"upper":[3,1.5,0.6,5.555555555555555]}'
if [ "$WHAT" = all ] || [ "$WHAT" = design ]; then
  # The curve design study (VALIDATION, Effort): 60 trips per type for each variant.
  # Rows 2-6 each add one change to the row above; the last two change one thing
  # from row 1. Session-1 curves: start on the 0.6 contour with a 2 A floor,
  # downhill regeneration also while pedalling; "u1pos" keeps u1 >= 0.
  add design-s1-u1pos effort --trips 60 --seed 1 --curves '{"start_efficiency":0.6,"start_min_current_a":2.0,"braking_share":1.0,"regen_min_speed_mps":1.5,"downhill_share":1.0,"downhill_pedalling_share":1.0,"cruise_accel_fade_mps2":[0.15,0.4],"cruise_speed_mps":[0.0,2.2222222222222223,2.7777777777777777,4.166666666666667,5.555555555555555,6.944444444444445],"cruise_current_a":[0.0,0.0,-0.6,-1.0,-1.3,-1.6]}' --bounds "$U1POS" --json
  add design-s1 effort --trips 60 --seed 1 --curves '{"start_efficiency":0.6,"start_min_current_a":2.0,"braking_share":1.0,"regen_min_speed_mps":1.5,"downhill_share":1.0,"downhill_pedalling_share":1.0,"cruise_accel_fade_mps2":[0.15,0.4],"cruise_speed_mps":[0.0,2.2222222222222223,2.7777777777777777,4.166666666666667,5.555555555555555,6.944444444444445],"cruise_current_a":[0.0,0.0,-0.6,-1.0,-1.3,-1.6]}' --json
  add design-no-pedal-downhill effort --trips 60 --seed 1 --curves '{"start_efficiency":0.6,"start_min_current_a":2.0,"braking_share":1.0,"regen_min_speed_mps":1.5,"downhill_share":1.0,"downhill_pedalling_share":0.0,"cruise_accel_fade_mps2":[0.15,0.4],"cruise_speed_mps":[0.0,2.2222222222222223,2.7777777777777777,4.166666666666667,5.555555555555555,6.944444444444445],"cruise_current_a":[0.0,0.0,-0.6,-1.0,-1.3,-1.6]}' --json
  add design-start-055 effort --trips 60 --seed 1 --curves '{"start_efficiency":0.55,"start_min_current_a":3.0,"braking_share":1.0,"regen_min_speed_mps":1.5,"downhill_share":1.0,"downhill_pedalling_share":0.0,"cruise_accel_fade_mps2":[0.15,0.4],"cruise_speed_mps":[0.0,2.2222222222222223,2.7777777777777777,4.166666666666667,5.555555555555555,6.944444444444445],"cruise_current_a":[0.0,0.0,-0.6,-1.0,-1.3,-1.6]}' --json
  add design-start-050 effort --trips 60 --seed 1 --curves '{"start_efficiency":0.5,"start_min_current_a":4.0,"braking_share":1.0,"regen_min_speed_mps":1.5,"downhill_share":1.0,"downhill_pedalling_share":0.0,"cruise_accel_fade_mps2":[0.15,0.4],"cruise_speed_mps":[0.0,2.2222222222222223,2.7777777777777777,4.166666666666667,5.555555555555555,6.944444444444445],"cruise_current_a":[0.0,0.0,-0.6,-1.0,-1.3,-1.6]}' --json
  add design-start-045 effort --trips 60 --seed 1 --curves '{"start_efficiency":0.45,"start_min_current_a":5.0,"braking_share":1.0,"regen_min_speed_mps":1.5,"downhill_share":1.0,"downhill_pedalling_share":0.0,"cruise_accel_fade_mps2":[0.15,0.4],"cruise_speed_mps":[0.0,2.2222222222222223,2.7777777777777777,4.166666666666667,5.555555555555555,6.944444444444445],"cruise_current_a":[0.0,0.0,-0.6,-1.0,-1.3,-1.6]}' --json
  add design-s1-u1pos-braking-06 effort --trips 60 --seed 1 --curves '{"start_efficiency":0.6,"start_min_current_a":2.0,"braking_share":0.6,"regen_min_speed_mps":1.5,"downhill_share":1.0,"downhill_pedalling_share":1.0,"cruise_accel_fade_mps2":[0.15,0.4],"cruise_speed_mps":[0.0,2.2222222222222223,2.7777777777777777,4.166666666666667,5.555555555555555,6.944444444444445],"cruise_current_a":[0.0,0.0,-0.6,-1.0,-1.3,-1.6]}' --bounds "$U1POS" --json
  add design-s1-u1pos-cruise-x2 effort --trips 60 --seed 1 --curves '{"start_efficiency":0.6,"start_min_current_a":2.0,"braking_share":1.0,"regen_min_speed_mps":1.5,"downhill_share":1.0,"downhill_pedalling_share":1.0,"cruise_accel_fade_mps2":[0.15,0.4],"cruise_speed_mps":[0.0,2.2222222222222223,2.7777777777777777,4.166666666666667,5.555555555555555,6.944444444444445],"cruise_current_a":[0.0,0.0,-1.2,-2.0,-2.6,-3.2]}' --bounds "$U1POS" --json
fi

failed=0
pids=()
names=()
# Wait for each job by its pid (its own exit status), then check it wrote one
# JSON document: `jq` on an empty file exits 0, so the size is tested first.
collect() {
  local k n
  for k in "${!pids[@]}"; do
    n="${names[$k]}"
    if ! wait "${pids[$k]}"; then
      echo "$n failed (see $OUT/$n.log)" >&2
      failed=1
    elif ! test -s "$OUT/$n.json" || ! jq -e . "$OUT/$n.json" > /dev/null; then
      echo "$n wrote no JSON report (see $OUT/$n.log)" >&2
      failed=1
    fi
  done
  pids=()
  names=()
}
for job in "${jobs_list[@]}"; do
  read -r name args <<< "$job"
  # Word splitting is the point: no argument holds a space (the JSON neither).
  # shellcheck disable=SC2086
  "$BIN" $args > "$OUT/$name.json" 2> "$OUT/$name.log" &
  pids+=("$!")
  names+=("$name")
  if [ "${#pids[@]}" -ge "$PAR" ]; then collect; fi
done
collect
echo "results in $OUT" >&2
exit "$failed"
