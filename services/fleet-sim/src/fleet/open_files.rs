//! How many files the fleet simulation may hold open.
//!
//! Every simulated bike keeps its outbox open for the whole run, as a real
//! bike agent does: the log and its `.lock` sidecar (bike-agent's
//! `outbox::Outbox`), two descriptors a bike. On top of that come fleetd's
//! SQLite connections (database, WAL and shared-memory files each), the
//! listening and accepted sockets of fleetd, the clients' pooled connections
//! and the runtime's own (epoll, eventfd). Many Linux sessions start with a
//! soft limit of 1024 open files, so a 500-bike fleet failed half-way through
//! its set-up with "Too many open files", after fleetd was already seeded.
//!
//! So before anything is opened the run raises its *soft* limit towards what
//! it needs, which any process may do up to its hard limit, and refuses at
//! once, with the numbers, when even the hard limit is too low. The soft limit
//! is only ever raised, never lowered, and never above the hard limit.

/// Descriptors each simulated bike holds for the whole run (outbox log and lock).
pub const PER_BIKE: u64 = 2;

/// Descriptors for everything that is not a bike. Measured (session 9,
/// 2026-12-13): a 100-bike, 2-day run with fleetd in-process peaked at 219
/// open descriptors, 200 of them the outboxes; 512 leaves room for an
/// external fleetd's connections, a busier HTTP pool and the plots.
pub const BASE: u64 = 512;

/// Descriptors a fleet of `bikes` needs.
pub fn needed(bikes: usize) -> u64 {
    BASE.saturating_add(PER_BIKE.saturating_mul(bikes as u64))
}

/// What to do about the limit: `Ok(None)` if the soft limit already
/// suffices, `Ok(Some(new_soft))` to raise it, an error when the hard limit
/// is too low.
pub fn plan(need: u64, soft: u64, hard: u64) -> Result<Option<u64>, String> {
    if soft >= need {
        return Ok(None);
    }
    if hard < need {
        return Err(format!(
            "this fleet needs about {need} open files ({PER_BIKE} per bike plus {BASE}), \
             and this process may open at most {hard} (the hard limit, `ulimit -Hn`); \
             raise it or simulate fewer bikes"
        ));
    }
    Ok(Some(need))
}

/// Raise this process's soft limit on open files to what `bikes` need.
/// Returns the limit in force afterwards (None where it cannot be read).
pub fn ensure_for(bikes: usize) -> anyhow::Result<Option<u64>> {
    os::ensure(needed(bikes))
}

#[cfg(target_os = "linux")]
mod os {
    use nix::sys::resource::{Resource, getrlimit, setrlimit};

    pub fn ensure(need: u64) -> anyhow::Result<Option<u64>> {
        let Ok((soft, hard)) = getrlimit(Resource::RLIMIT_NOFILE) else {
            return Ok(None);
        };
        match super::plan(need, soft, hard).map_err(anyhow::Error::msg)? {
            None => Ok(Some(soft)),
            Some(new_soft) => {
                setrlimit(Resource::RLIMIT_NOFILE, new_soft, hard).map_err(|e| {
                    anyhow::anyhow!(
                        "this fleet needs about {need} open files, the soft limit is {soft} \
                         and raising it to {new_soft} failed: {e}"
                    )
                })?;
                tracing::debug!(soft, new_soft, hard, "raised the open-file limit");
                Ok(Some(new_soft))
            }
        }
    }
}

#[cfg(not(target_os = "linux"))]
mod os {
    /// Elsewhere the limit is left to the user; an exhausted one shows as
    /// the OS's own "too many open files".
    pub fn ensure(_need: u64) -> anyhow::Result<Option<u64>> {
        Ok(None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fleet_needs_two_descriptors_a_bike_on_top_of_the_base() {
        assert_eq!(needed(0), BASE);
        assert_eq!(needed(500), BASE + 1000);
        assert_eq!(needed(usize::MAX), u64::MAX, "saturates, never wraps");
    }

    #[test]
    fn the_soft_limit_is_raised_only_when_short_and_never_past_the_hard_one() {
        // Enough already: left alone, even if it is far above the need.
        assert_eq!(plan(1512, 1512, 4096), Ok(None));
        assert_eq!(plan(1512, 65_536, 65_536), Ok(None));
        // Short: raised to exactly the need.
        assert_eq!(plan(1512, 1024, 524_288), Ok(Some(1512)));
        assert_eq!(plan(1512, 1024, 1512), Ok(Some(1512)));
        // The hard limit is too low: refused, with both numbers.
        let e = plan(1512, 1024, 1024).unwrap_err();
        assert!(e.contains("1512") && e.contains("1024"), "{e}");
    }
}
