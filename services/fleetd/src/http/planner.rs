//! The planner pool: how a request runs ems-core's planner (`POST /v1/plans`,
//! routed reservations with elevations).
//!
//! A plan is up to seconds of CPU, so it runs on tokio's blocking pool, never
//! on the threads that serve the lock reports, and at most `PLAN_CONCURRENCY`
//! at once per process: a request beyond that gets a 503 with `Retry-After`
//! rather than queueing work its client may have given up on. A blocking task
//! cannot be preempted, so each plan gets a cancel flag that is raised when
//! the request that asked for it is gone (the request timeout fired or the
//! client hung up: axum drops the handler's future, and with it the guard
//! below). ems-core's planner looks at the flag between units of work
//! ([`Cancel`]), so the core and the permit come back within milliseconds.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use ems_core::plan::Cancel;

use super::error::{ApiError, Code};
use crate::AppState;

/// Raises the flag when dropped: on the handler's way out, whether the plan
/// finished (then nobody looks at it any more) or the request was dropped
/// mid-way (then the plan stops).
struct CancelOnDrop(Arc<AtomicBool>);

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

/// Run `work` on the blocking pool under one of the planner's permits, with a
/// [`Cancel`] that is raised if this future is dropped before `work` ends
/// (counted in `/metrics` as `fleetd_plans_abandoned_total`). 503 when every
/// permit is taken.
pub async fn run<T, F>(s: &AppState, work: F) -> Result<T, ApiError>
where
    T: Send + 'static,
    F: FnOnce(Cancel<'_>) -> T + Send + 'static,
{
    let permit = s
        .planner
        .clone()
        .try_acquire_owned()
        .map_err(|_| Code::PlannerBusy)?;
    let flag = Arc::new(AtomicBool::new(false));
    let _cancel_on_drop = CancelOnDrop(flag.clone());
    let state = s.clone();
    tokio::task::spawn_blocking(move || {
        let _permit = permit;
        let out = work(Cancel::on(&flag));
        if flag.load(Ordering::Relaxed) {
            state.metrics.plan_abandoned();
        }
        out
    })
    .await
    .map_err(|e| ApiError::new(Code::Internal, format!("the planner task failed: {e}")))
}
