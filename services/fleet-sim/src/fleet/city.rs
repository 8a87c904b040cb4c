//! The simulated city: a box of real coordinates (central Milan, where the
//! CS paper's trial ran), riders with habits, and the daily demand.
//!
//! Each rider has a home and a work place and a type (sedentary, fit,
//! athletic, in equal shares). Riders are creatures of habit, as the paper's
//! users are: mornings they ride home → work, evenings work → home, and a few
//! rides in between go somewhere else. Demand per rider is Poisson with the
//! mean that gives ν rides per bike per day over the fleet, spread over the
//! day by a commuter pattern (peaks at 08:00 and 18:00).

use ems_core::rider::RiderType;
use rand::Rng;
use rand_pcg::Pcg64Mcg;

/// The city box, WGS84 degrees: (south, west, north, east).
pub const CITY_BOX: (f64, f64, f64, f64) = (45.440, 9.140, 45.500, 9.240);

/// A point in the city, WGS84 degrees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Place {
    /// Latitude.
    pub lat: f64,
    /// Longitude.
    pub lon: f64,
}

impl Place {
    /// A uniform random place in the box.
    pub fn random(rng: &mut Pcg64Mcg) -> Self {
        let (s, w, n, e) = CITY_BOX;
        Self {
            lat: rng.random_range(s..n),
            lon: rng.random_range(w..e),
        }
    }

    /// Great-circle distance, m (ems-core's haversine, the one the GPX parser uses).
    pub fn distance_m(&self, other: &Place) -> f64 {
        ems_core::plan::profile::haversine_m(self.lat, self.lon, other.lat, other.lon)
    }
}

/// A simulated rider's habits.
#[derive(Debug, Clone)]
pub struct RiderHabits {
    /// Type.
    pub kind: RiderType,
    /// Home.
    pub home: Place,
    /// Work.
    pub work: Place,
    /// Mean rides per day.
    pub rides_per_day: f64,
}

/// Door-to-door speed including stops, m/s, by type (what sets a ride's duration).
pub fn door_to_door_speed_mps(kind: RiderType) -> f64 {
    match kind {
        RiderType::Sedentary => 11.0 / 3.6,
        RiderType::Fit => 13.0 / 3.6,
        RiderType::Athletic => 15.0 / 3.6,
    }
}

/// Ride duration from origin to destination, s (5 to 45 minutes).
pub fn ride_duration_s(kind: RiderType, from: &Place, to: &Place) -> f64 {
    // Streets are not straight: 1.3 × the straight line.
    (1.3 * from.distance_m(to) / door_to_door_speed_mps(kind)).clamp(300.0, 2700.0)
}

/// `n` riders sharing `rides_per_day_total` rides a day.
pub fn make_riders(n: usize, rides_per_day_total: f64, rng: &mut Pcg64Mcg) -> Vec<RiderHabits> {
    (0..n)
        .map(|i| RiderHabits {
            kind: RiderType::ALL[i % 3],
            home: Place::random(rng),
            work: Place::random(rng),
            rides_per_day: rides_per_day_total / n as f64,
        })
        .collect()
}

/// One wish to ride.
#[derive(Debug, Clone, Copy)]
pub struct Request {
    /// Seconds since the simulation start.
    pub t_s: f64,
    /// Rider index.
    pub rider: usize,
    /// Where the rider is.
    pub from: Place,
    /// Where the rider goes.
    pub to: Place,
}

/// Largest mean drawn by Knuth's method in one piece: e^-mean must stay a
/// normal f64 (above about e^-708), or the product of uniforms it is
/// compared with underflows to zero first and the draw stops near 745
/// whatever the mean.
const POISSON_PIECE: f64 = 500.0;

/// A Poisson draw (Knuth's method). A mean above [`POISSON_PIECE`] (a few
/// riders sharing a large fleet's demand, `--riders`) is drawn as a sum of
/// draws of at most that mean each: a sum of independent Poisson variables
/// is Poisson with the summed mean. Means up to it draw exactly as before.
/// (`rand_distr`, which has a Poisson sampler, is not a dependency.)
fn poisson(mean: f64, rng: &mut Pcg64Mcg) -> u32 {
    let mut left = mean;
    let mut total = 0u32;
    while left > 0.0 {
        let piece = left.min(POISSON_PIECE);
        left -= piece;
        total = total.saturating_add(knuth_poisson(piece, rng));
    }
    total
}

/// Knuth's Poisson draw, for a mean of at most [`POISSON_PIECE`].
fn knuth_poisson(mean: f64, rng: &mut Pcg64Mcg) -> u32 {
    let l = (-mean).exp();
    let (mut k, mut p) = (0u32, 1.0);
    loop {
        p *= rng.random_range(0.0..1.0);
        if p <= l {
            return k;
        }
        k += 1;
    }
}

/// Time of day of a ride, s: the commuter pattern.
fn time_of_day_s(rng: &mut Pcg64Mcg) -> f64 {
    let normal = |rng: &mut Pcg64Mcg| {
        let u1: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
        let u2: f64 = rng.random_range(0.0..1.0);
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    };
    let x: f64 = rng.random_range(0.0..1.0);
    let hour = if x < 0.35 {
        8.0 + 1.0 * normal(rng)
    } else if x < 0.70 {
        18.0 + 1.5 * normal(rng)
    } else if x < 0.90 {
        rng.random_range(10.0..16.0)
    } else {
        rng.random_range(19.0..23.5)
    };
    hour.clamp(5.0, 23.9) * 3600.0
}

/// The requests of day `day` (0-based) for every rider, sorted by time.
pub fn day_requests(riders: &[RiderHabits], day: u32, rng: &mut Pcg64Mcg) -> Vec<Request> {
    let mut out = Vec::new();
    for (i, r) in riders.iter().enumerate() {
        for _ in 0..poisson(r.rides_per_day, rng) {
            let tod = time_of_day_s(rng);
            let (from, to) = if rng.random_bool(0.1) {
                (
                    if tod < 12.0 * 3600.0 { r.home } else { r.work },
                    Place::random(rng),
                )
            } else if tod < 13.0 * 3600.0 {
                (r.home, r.work)
            } else {
                (r.work, r.home)
            };
            out.push(Request {
                t_s: day as f64 * 86_400.0 + tod,
                rider: i,
                from,
                to,
            });
        }
    }
    out.sort_by(|a, b| a.t_s.total_cmp(&b.t_s).then(a.rider.cmp(&b.rider)));
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn demand_matches_the_requested_rides_per_day() {
        let mut rng = Pcg64Mcg::seed_from_u64(1);
        let riders = make_riders(300, 600.0, &mut rng);
        let n: usize = (0..10)
            .map(|d| day_requests(&riders, d, &mut rng).len())
            .sum();
        let per_day = n as f64 / 10.0;
        assert!((per_day - 600.0).abs() < 30.0, "{per_day}");
    }

    #[test]
    fn a_poisson_draw_of_a_large_mean_has_that_mean() {
        // Knuth's method alone stops near 745 for any mean above it.
        let mut rng = Pcg64Mcg::seed_from_u64(2);
        for mean in [800.0, 3000.0] {
            let n = 200;
            let sum: u64 = (0..n).map(|_| poisson(mean, &mut rng) as u64).sum();
            let m = sum as f64 / n as f64;
            // The sample mean's standard deviation is sqrt(mean / n) (< 4).
            assert!((m - mean).abs() < 20.0, "mean {mean}: drew {m}");
        }
    }

    #[test]
    fn a_small_mean_draws_as_before() {
        let mut a = Pcg64Mcg::seed_from_u64(5);
        let mut b = a.clone();
        for _ in 0..100 {
            assert_eq!(poisson(2.5, &mut a), knuth_poisson(2.5, &mut b));
        }
    }

    #[test]
    fn haversine_of_a_known_distance() {
        // One degree of latitude is 111.2 km on the mean sphere.
        let a = Place {
            lat: 45.0,
            lon: 9.0,
        };
        let b = Place {
            lat: 46.0,
            lon: 9.0,
        };
        assert!((a.distance_m(&b) - 111_195.0).abs() < 10.0);
    }
}
