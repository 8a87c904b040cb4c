//! Exponential backoff with full jitter.
//!
//! The n-th retry waits a uniform random time in `[0, min(cap, base·2ⁿ)]`
//! ("full jitter"): a fleet of bikes that lost the server at the same moment
//! does not come back in lock-step and hammer it. The generator is seeded so
//! a simulated fleet replays exactly.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use std::time::Duration;

/// Retry delays for one operation.
#[derive(Debug, Clone)]
pub struct Backoff {
    base: Duration,
    cap: Duration,
    attempt: u32,
    rng: Pcg64Mcg,
}

impl Backoff {
    /// Delays start at `base` and never exceed `cap`.
    pub fn new(base: Duration, cap: Duration, seed: u64) -> Self {
        Self {
            base,
            cap,
            attempt: 0,
            rng: Pcg64Mcg::seed_from_u64(seed),
        }
    }

    /// The upper bound of the next delay: `min(cap, base·2ⁿ)`.
    ///
    /// In whole nanoseconds saturated at u64::MAX (584 years): `as u64` kept
    /// the low 64 bits of a longer duration, so a cap of 585 years (a "no
    /// cap" written as a big number) came out as 0.29 s, and others as 0.
    pub fn ceiling(&self) -> Duration {
        let ns = |d: Duration| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX);
        let factor = 1u64.checked_shl(self.attempt.min(32)).unwrap_or(u64::MAX);
        let ceiling_ns = ns(self.base).saturating_mul(factor);
        Duration::from_nanos(ceiling_ns.min(ns(self.cap)))
    }

    /// The next delay, and count the attempt.
    pub fn next_delay(&mut self) -> Duration {
        let ceiling = self.ceiling();
        self.attempt = self.attempt.saturating_add(1);
        let ns = ceiling.as_nanos() as u64;
        Duration::from_nanos(if ns == 0 {
            0
        } else {
            self.rng.random_range(0..=ns)
        })
    }

    /// The next delay, but no shorter than `floor` (a server's
    /// `Retry-After`): the jitter still spreads the fleet above the floor the
    /// server set, and the attempt is counted as usual.
    pub fn next_delay_at_least(&mut self, floor: Duration) -> Duration {
        self.next_delay().max(floor)
    }

    /// Attempts so far.
    pub fn attempts(&self) -> u32 {
        self.attempt
    }

    /// Start again after a success.
    pub fn reset(&mut self) {
        self.attempt = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn delays_grow_exponentially_up_to_the_cap_and_are_jittered() {
        let mut b = Backoff::new(Duration::from_millis(100), Duration::from_secs(5), 1);
        let mut ceilings = vec![];
        let mut delays = vec![];
        for _ in 0..10 {
            ceilings.push(b.ceiling());
            delays.push(b.next_delay());
        }
        assert_eq!(ceilings[0], Duration::from_millis(100));
        assert_eq!(ceilings[3], Duration::from_millis(800));
        assert_eq!(ceilings[9], Duration::from_secs(5));
        assert!(delays.iter().zip(&ceilings).all(|(d, c)| d <= c));
        // Jitter: not every delay sits at its ceiling.
        assert!(delays.iter().zip(&ceilings).any(|(d, c)| d < c));
        b.reset();
        assert_eq!(b.ceiling(), Duration::from_millis(100));
    }

    #[test]
    fn a_floor_lengthens_short_delays_and_keeps_long_ones() {
        let mut b = Backoff::new(Duration::from_millis(100), Duration::from_secs(5), 1);
        for _ in 0..5 {
            assert!(b.next_delay_at_least(Duration::from_secs(2)) >= Duration::from_secs(2));
        }
        assert_eq!(b.attempts(), 5);
        let mut free = Backoff::new(Duration::from_millis(100), Duration::from_secs(5), 1);
        let mut floored = free.clone();
        for _ in 0..10 {
            assert_eq!(
                free.next_delay(),
                floored.next_delay_at_least(Duration::ZERO),
                "a zero floor changes nothing"
            );
        }
    }

    /// Durations past u64::MAX nanoseconds saturate instead of wrapping: a
    /// 585-year cap was a 0.29 s one, a 1170-year base a 0.58 s one.
    #[test]
    fn a_cap_or_base_beyond_584_years_saturates_instead_of_wrapping() {
        let years_585 = Duration::from_secs(18_446_744_074);
        let mut b = Backoff::new(Duration::from_secs(1), years_585, 1);
        for _ in 0..40 {
            b.next_delay();
        }
        assert_eq!(b.ceiling(), Duration::from_secs(1 << 32));
        let b = Backoff::new(years_585 * 2, Duration::MAX, 1);
        assert_eq!(b.ceiling(), Duration::from_nanos(u64::MAX));
    }

    #[test]
    fn same_seed_same_delays() {
        let run = |seed| {
            let mut b = Backoff::new(Duration::from_millis(50), Duration::from_secs(60), seed);
            (0..8).map(|_| b.next_delay()).collect::<Vec<_>>()
        };
        assert_eq!(run(3), run(3));
        assert_ne!(run(3), run(4));
    }
}
