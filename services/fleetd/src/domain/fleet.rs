//! Fleet statistics and summary figures, as pure functions over rows the store
//! hands over.
//!
//! The statistics that set P̄_goal (ν, t̄_ride) come only from bike-reported
//! ride times (`ended_at`, `duration_s` of lock reports), never from the
//! server's clock: a simulated fleet running faster than real time is
//! measured right.

use ems_core::fleet::{DAY_S, FleetStats};
use ems_core::params::BikeParams;
use serde::Serialize;

use super::setpoint::{StatsSource, default_stats, fleet_stats};

/// Aggregate of completed rides inside the statistics window.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RideAggregate {
    /// Completed rides.
    pub rides: i64,
    /// Mean bike-reported duration, s.
    pub mean_duration_s: f64,
    /// Earliest ride start (bike-reported end − duration), ms since epoch.
    pub first_start_ms: i64,
    /// Latest bike-reported ride end, ms since epoch.
    pub last_end_ms: i64,
    /// Bikes in service.
    pub bikes: i64,
}

/// ν and t̄_ride from the aggregate, or ems-core's defaults while the fleet
/// has fewer than `min_rides` rides or the measurement is not usable.
///
/// ν = rides / bikes / observed days, where the observed span is the stretch
/// of bike time the rides cover (at most the window): a young fleet is not
/// diluted by days it did not exist.
pub fn stats_from(
    agg: &RideAggregate,
    min_rides: u32,
    window_s: f64,
    bike: &BikeParams,
) -> (FleetStats, StatsSource) {
    if agg.rides < i64::from(min_rides.max(1)) || agg.bikes <= 0 {
        return (default_stats(bike), StatsSource::Default);
    }
    let span_s = ((agg.last_end_ms - agg.first_start_ms) as f64 / 1000.0)
        .max(agg.mean_duration_s)
        .min(window_s.max(1.0));
    let nu = agg.rides as f64 / agg.bikes as f64 / (span_s / DAY_S);
    let s = fleet_stats(nu, agg.mean_duration_s, bike);
    if s.power_goal_w().is_ok() {
        (s, StatsSource::Measured)
    } else {
        (default_stats(bike), StatsSource::Default)
    }
}

/// Median of a list (NaN-free input).
pub fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    })
}

/// One bin of the SoC histogram.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HistogramBin {
    /// Lower edge (fraction).
    pub from: f64,
    /// Upper edge (fraction; the last bin includes 1.0).
    pub to: f64,
    /// Bikes in the bin.
    pub count: u64,
}

/// Ten equal SoC bins over 0..1.
pub fn histogram(socs: &[f64]) -> Vec<HistogramBin> {
    let mut bins: Vec<HistogramBin> = (0..10)
        .map(|i| HistogramBin {
            from: i as f64 / 10.0,
            to: (i + 1) as f64 / 10.0,
            count: 0,
        })
        .collect();
    for &s in socs {
        let i = ((s * 10.0).floor() as usize).min(9);
        bins[i].count += 1;
    }
    bins
}

/// A SoC sample of one bike.
#[derive(Debug, Clone, PartialEq)]
pub struct SocSample {
    /// Bike.
    pub bike_id: String,
    /// Time, ms since epoch.
    pub at_ms: i64,
    /// SoC, fraction.
    pub soc: f64,
    /// Whether this sample is a lock report (it ends a ride).
    pub after_ride: bool,
}

/// Energy drained while idle, Wh: the SoC drops between consecutive samples of
/// a bike that are not across a ride (a lock report ends a ride), times the
/// capacity. `samples` must be ordered by bike, then time (then id, for
/// samples of one bike at the same time).
///
/// The specification of `Store::idle_drain_wh`, which computes the same sum
/// in SQL (a test holds the two equal): a window of 30 days of a large fleet
/// is millions of samples, too many to hand over as a slice.
pub fn idle_drain_wh(samples: &[SocSample], capacity_wh: f64) -> f64 {
    samples
        .windows(2)
        .filter(|w| w[0].bike_id == w[1].bike_id && !w[1].after_ride && w[1].soc < w[0].soc)
        .map(|w| (w[0].soc - w[1].soc) * capacity_wh)
        .sum()
}

/// End of bucket `b` (1 ..= `buckets`) of the mean-SoC series over
/// `from_ms..to_ms`: `from_ms + span · b / buckets` in whole milliseconds,
/// rounded down, with the span at least 1 ms. Integer arithmetic, so that the
/// store's SQL can find each sample's bucket exactly (see
/// [`series_bucket_of`]); the last bucket ends at `to_ms`.
pub fn series_bucket_end(from_ms: i64, to_ms: i64, buckets: usize, b: usize) -> i64 {
    let span = i128::from((to_ms - from_ms).max(1));
    let n = buckets.max(1) as i128;
    from_ms + (span * b as i128 / n) as i64
}

/// The bucket of a sample at `at_ms` (`from_ms ..= to_ms`): the first `b` whose
/// [`series_bucket_end`] is at or after it, i.e. `max(1, ⌈(at − from) · n /
/// span⌉)`, because `⌊span · b / n⌋ ≥ x` exactly when `span · b / n ≥ x` for a
/// whole number x. The store's SQL computes the same expression.
pub fn series_bucket_of(from_ms: i64, to_ms: i64, buckets: usize, at_ms: i64) -> usize {
    let span = i128::from((to_ms - from_ms).max(1));
    let n = buckets.max(1) as i128;
    let x = i128::from(at_ms - from_ms);
    ((x * n + span - 1) / span).max(1) as usize
}

/// Fleet mean SoC at the end of each of `buckets` equal steps from `from_ms` to
/// `to_ms` ([`series_bucket_end`]): the mean of each bike's latest sample so far.
/// `samples` must be ordered by time (then id, for samples of one bike at the
/// same time). Buckets before any sample are `None`.
///
/// The specification of `Store::mean_soc_series`, which gets the same series
/// from one SQL aggregate ([`mean_soc_from_bucket_sums`]).
pub fn mean_soc_series(
    samples: &[SocSample],
    from_ms: i64,
    to_ms: i64,
    buckets: usize,
) -> Vec<(i64, Option<f64>)> {
    let mut latest: std::collections::HashMap<&str, f64> = std::collections::HashMap::new();
    let mut out = Vec::with_capacity(buckets);
    let mut i = 0;
    for b in 1..=buckets {
        let t = series_bucket_end(from_ms, to_ms, buckets, b);
        while i < samples.len() && samples[i].at_ms <= t {
            latest.insert(&samples[i].bike_id, samples[i].soc);
            i += 1;
        }
        let mean = (!latest.is_empty()).then(|| latest.values().sum::<f64>() / latest.len() as f64);
        out.push((t, mean));
    }
    out
}

/// What one bucket of the mean-SoC series adds, as the store aggregates the
/// samples of the window: each sample adds its SoC less the bike's previous
/// sample's in the window (its whole SoC if it is the bike's first), so the
/// additions up to a bucket sum to the SoC of every bike's latest sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SocBucketSums {
    /// Bucket, 1 ..= buckets ([`series_bucket_of`]; 0 counts as 1).
    pub bucket: i64,
    /// Sum of the samples' SoC changes, fraction.
    pub soc_change: f64,
    /// Bikes whose first sample of the window falls in this bucket.
    pub new_bikes: i64,
}

/// The mean-SoC series ([`mean_soc_series`]) from the per-bucket sums, in
/// bucket order (a bucket without samples may be missing; a bucket 0 counts in
/// the first): running totals of the fleet's summed latest SoC and of the
/// bikes seen, divided at each bucket's end.
pub fn mean_soc_from_bucket_sums(
    sums: &[SocBucketSums],
    from_ms: i64,
    to_ms: i64,
    buckets: usize,
) -> Vec<(i64, Option<f64>)> {
    let (mut soc_total, mut bikes) = (0.0, 0i64);
    let mut next = sums.iter().peekable();
    (1..=buckets)
        .map(|b| {
            while let Some(s) = next.next_if(|s| s.bucket <= b as i64) {
                soc_total += s.soc_change;
                bikes += s.new_bikes;
            }
            let mean = (bikes > 0).then(|| soc_total / bikes as f64);
            (series_bucket_end(from_ms, to_ms, buckets, b), mean)
        })
        .collect()
}

/// The battery event a SoC change crosses into, if any: `battery_low` on
/// falling below `low`, `battery_charged` on rising to `charged` (MDS names).
pub fn battery_event(old: f64, new: f64, low: f64, charged: f64) -> Option<&'static str> {
    if old >= low && new < low {
        Some("battery_low")
    } else if old < charged && new >= charged {
        Some("battery_charged")
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn battery_events_fire_on_crossing_only() {
        assert_eq!(battery_event(0.25, 0.15, 0.2, 0.8), Some("battery_low"));
        assert_eq!(battery_event(0.15, 0.10, 0.2, 0.8), None);
        assert_eq!(battery_event(0.79, 0.81, 0.2, 0.8), Some("battery_charged"));
        assert_eq!(battery_event(0.5, 0.6, 0.2, 0.8), None);
    }

    use super::*;

    fn sample(bike: &str, at_ms: i64, soc: f64, after_ride: bool) -> SocSample {
        SocSample {
            bike_id: bike.into(),
            at_ms,
            soc,
            after_ride,
        }
    }

    #[test]
    fn young_fleet_uses_defaults() {
        let bike = BikeParams::default();
        let agg = RideAggregate {
            rides: 3,
            mean_duration_s: 600.0,
            first_start_ms: 0,
            last_end_ms: 3_600_000,
            bikes: 10,
        };
        let (s, src) = stats_from(&agg, 20, 7.0 * DAY_S, &bike);
        assert_eq!(src, StatsSource::Default);
        assert_eq!(s.rides_per_bike_per_day, 3.0);
    }

    #[test]
    fn nu_comes_from_bike_reported_times() {
        let bike = BikeParams::default();
        // 40 rides on 10 bikes over 2 days of bike time: ν = 2 rides/bike/day.
        let agg = RideAggregate {
            rides: 40,
            mean_duration_s: 900.0,
            first_start_ms: 0,
            last_end_ms: 2 * 86_400_000,
            bikes: 10,
        };
        let (s, src) = stats_from(&agg, 20, 7.0 * DAY_S, &bike);
        assert_eq!(src, StatsSource::Measured);
        assert!((s.rides_per_bike_per_day - 2.0).abs() < 1e-12);
        assert_eq!(s.mean_ride_s, 900.0);
        assert_eq!(s.idle_load_w, bike.loads.idle_w);
    }

    #[test]
    fn impossible_measurements_fall_back_to_defaults() {
        let bike = BikeParams::default();
        // Rides back to back around the clock: riding fraction ≥ 1.
        let agg = RideAggregate {
            rides: 1000,
            mean_duration_s: 3600.0,
            first_start_ms: 0,
            last_end_ms: 86_400_000,
            bikes: 1,
        };
        assert_eq!(
            stats_from(&agg, 20, 7.0 * DAY_S, &bike).1,
            StatsSource::Default
        );
    }

    #[test]
    fn median_and_histogram() {
        assert_eq!(median(&mut [0.3, 0.1, 0.2]), Some(0.2));
        assert_eq!(median(&mut [0.4, 0.1, 0.2, 0.3]), Some(0.25));
        assert_eq!(median(&mut []), None);
        let h = histogram(&[0.0, 0.05, 0.55, 1.0]);
        assert_eq!(h[0].count, 2);
        assert_eq!(h[5].count, 1);
        assert_eq!(h[9].count, 1);
    }

    #[test]
    fn idle_drain_skips_rides_and_charging() {
        let s = vec![
            sample("a", 0, 0.60, false),
            sample("a", 10, 0.59, false), // idle: 0.01 drained
            sample("a", 20, 0.50, true),  // across a ride: not idle
            sample("a", 30, 0.55, false), // rose: not a drain
            sample("b", 0, 0.80, false),
            sample("b", 10, 0.78, false), // idle: 0.02
        ];
        assert!((idle_drain_wh(&s, 100.0) - 3.0).abs() < 1e-9);
    }

    /// The bucket a sample is put in is the first whose end is at or after
    /// it, for spans that divide evenly and spans that do not, and for a
    /// window shorter than its buckets.
    #[test]
    fn a_sample_goes_to_the_first_bucket_ending_at_or_after_it() {
        for (from, to, n) in [
            (0, 30, 3),
            (1_000, 87_400_000, 48),
            (5, 5 + 86_399_999, 48),
            (7, 107, 48),
            (0, 10, 48),
            (100, 100, 4),
        ] {
            let last = series_bucket_end(from, to, n, n);
            assert_eq!(last, from + (to - from).max(1), "{from}..{to}/{n}");
            let step = ((last - from) / 997).max(1);
            let mut at = from;
            while at <= last {
                let b = series_bucket_of(from, to, n, at);
                assert!((1..=n).contains(&b), "{at}: bucket {b}");
                assert!(series_bucket_end(from, to, n, b) >= at, "{at}: bucket {b}");
                if b > 1 {
                    assert!(
                        series_bucket_end(from, to, n, b - 1) < at,
                        "{at}: bucket {b}"
                    );
                }
                at += step;
            }
        }
    }

    /// The series built from per-bucket sums (what the store's SQL returns) is
    /// the series of the specification.
    #[test]
    fn bucket_sums_give_the_latest_sample_mean() {
        let s = vec![
            sample("a", 5, 0.4, false),
            sample("b", 15, 0.8, false),
            sample("a", 25, 0.6, false),
        ];
        let sums = [
            SocBucketSums {
                bucket: 1,
                soc_change: 0.4,
                new_bikes: 1,
            },
            SocBucketSums {
                bucket: 2,
                soc_change: 0.8,
                new_bikes: 1,
            },
            SocBucketSums {
                bucket: 3,
                soc_change: 0.6 - 0.4,
                new_bikes: 0,
            },
        ];
        let want = mean_soc_series(&s, 0, 30, 3);
        let got = mean_soc_from_bucket_sums(&sums, 0, 30, 3);
        assert_eq!(got.len(), want.len());
        for (g, w) in got.iter().zip(&want) {
            assert_eq!(g.0, w.0);
            assert!(
                (g.1.unwrap() - w.1.unwrap()).abs() < 1e-12,
                "{got:?} {want:?}"
            );
        }
        assert_eq!(
            mean_soc_from_bucket_sums(&sums[1..], 0, 30, 2)[0],
            (15, None)
        );
    }

    #[test]
    fn mean_soc_series_tracks_latest_per_bike() {
        let s = vec![
            sample("a", 5, 0.4, false),
            sample("b", 15, 0.8, false),
            sample("a", 25, 0.6, false),
        ];
        let series = mean_soc_series(&s, 0, 30, 3);
        assert_eq!(series[0], (10, Some(0.4)));
        assert!((series[1].1.unwrap() - 0.6).abs() < 1e-12);
        assert!((series[2].1.unwrap() - 0.7).abs() < 1e-12);
    }
}
