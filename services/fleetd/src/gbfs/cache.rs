//! The rendered `vehicle_status` feed, served again while it is still true.
//!
//! The feed is public and lists the whole fleet: every request read every
//! bike in service with its open rental and its last unreported ride, so a
//! client polling in a loop put one full scan on the database per request.
//! The body is now kept with the process's write generation
//! ([`crate::Inner::write_generation`]) at the moment its read began, and is
//! served again while that generation has not moved and it is younger than
//! `GBFS_CACHE_S` (1 s by default). Why both:
//!
//! - the generation makes a change made through this process visible at
//!   once (a reserved bike is `is_reserved` in the next answer);
//! - the age bounds what another replica's writes (or the database changed
//!   behind fleetd's back) can leave stale: one second, well inside the
//!   feed's own `ttl` of 60 s that clients cache for.
//!
//! Misses take turns (one rebuild at a time), and one that waited takes the
//! body its predecessor built if that build began after the waiter arrived
//! (its generation is at least the one the waiter saw): it then shows every
//! write that was answered before the request came. So a burst of requests
//! costs one read, and under a stream of writes the feed is read at most
//! once per build time, never once per request. With the cache off
//! (`GBFS_CACHE_S=0`) every request reads the database on its own, as before.
//!
//! What a generation cannot see: a write committed after its request was
//! answered (on SQLite a lock report is committed by a batch writer, and a
//! request that timed out is answered before its batch commits). Such a
//! write shows once the body is older than `GBFS_CACHE_S`.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

#[derive(Debug)]
struct Built {
    generation: u64,
    at: Instant,
    body: Arc<str>,
}

/// One cached body (see the module docs).
#[derive(Debug, Default)]
pub struct FeedCache {
    last: Mutex<Option<Built>>,
    rebuild: tokio::sync::Mutex<()>,
}

impl FeedCache {
    /// The kept body if it was read at generation `since` or later and is
    /// younger than `max_age`.
    fn fresh(&self, since: u64, max_age: Duration) -> Option<Arc<str>> {
        let last = self.last.lock().unwrap_or_else(|e| e.into_inner());
        last.as_ref()
            .filter(|b| b.generation >= since && b.at.elapsed() < max_age)
            .map(|b| b.body.clone())
    }

    /// The cached body if it is fresh for `generation()` and `max_age`,
    /// otherwise what `build` renders (then kept). A zero `max_age` turns the
    /// cache off. An error from `build` is returned and nothing is kept.
    pub async fn get_or_build<E, F, Fut>(
        &self,
        generation: impl Fn() -> u64,
        max_age: Duration,
        build: F,
    ) -> Result<Arc<str>, E>
    where
        F: FnOnce() -> Fut,
        Fut: Future<Output = Result<String, E>>,
    {
        if max_age.is_zero() {
            return build().await.map(Arc::from);
        }
        let arrived = generation();
        if let Some(b) = self.fresh(arrived, max_age) {
            return Ok(b);
        }
        let _turn = self.rebuild.lock().await;
        if let Some(b) = self.fresh(arrived, max_age) {
            return Ok(b);
        }
        // Read before the build: a write that commits while the feed is being
        // read moves the generation past this one, and the next request rebuilds.
        let g = generation();
        let at = Instant::now();
        let body: Arc<str> = build().await?.into();
        *self.last.lock().unwrap_or_else(|e| e.into_inner()) = Some(Built {
            generation: g,
            at,
            body: body.clone(),
        });
        Ok(body)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};

    async fn get(c: &FeedCache, g: &AtomicU64, age: Duration, builds: &AtomicUsize) -> Arc<str> {
        c.get_or_build::<(), _, _>(
            || g.load(Ordering::SeqCst),
            age,
            || async {
                let n = builds.fetch_add(1, Ordering::SeqCst) + 1;
                Ok(format!("body {n}"))
            },
        )
        .await
        .unwrap()
    }

    #[tokio::test]
    async fn serves_again_until_a_write_or_the_age_limit() {
        let (c, g, builds) = (FeedCache::default(), AtomicU64::new(0), AtomicUsize::new(0));
        let hour = Duration::from_secs(3600);
        assert_eq!(&*get(&c, &g, hour, &builds).await, "body 1");
        assert_eq!(&*get(&c, &g, hour, &builds).await, "body 1", "served again");
        g.fetch_add(1, Ordering::SeqCst);
        assert_eq!(
            &*get(&c, &g, hour, &builds).await,
            "body 2",
            "a write invalidates"
        );
        assert_eq!(
            &*get(&c, &g, Duration::ZERO, &builds).await,
            "body 3",
            "age 0: off"
        );
        assert_eq!(&*get(&c, &g, Duration::ZERO, &builds).await, "body 4");
    }

    /// A request that waited for a rebuild takes its body if that build
    /// began after the request arrived, even when a write came meanwhile: it
    /// is fresh for that request. One that arrived after the write rebuilds.
    #[tokio::test]
    async fn a_waiter_takes_a_body_built_after_it_arrived() {
        let (c, g, builds) = (FeedCache::default(), AtomicU64::new(5), AtomicUsize::new(0));
        let hour = Duration::from_secs(3600);
        assert_eq!(&*get(&c, &g, hour, &builds).await, "body 1");
        // As if it had arrived at generation 4 and waited for the build at 5.
        let waited = c
            .get_or_build::<(), _, _>(|| 4, hour, || async { Ok("never".to_owned()) })
            .await
            .unwrap();
        assert_eq!(&*waited, "body 1");
        g.fetch_add(1, Ordering::SeqCst);
        assert_eq!(&*get(&c, &g, hour, &builds).await, "body 2");
    }

    #[tokio::test]
    async fn a_failed_build_keeps_nothing() {
        let c = FeedCache::default();
        let hour = Duration::from_secs(3600);
        let r = c
            .get_or_build(|| 0, hour, || async { Err::<String, _>("db down") })
            .await;
        assert_eq!(r.unwrap_err(), "db down");
        let ok = c
            .get_or_build::<&str, _, _>(|| 0, hour, || async { Ok("fine".into()) })
            .await;
        assert_eq!(&*ok.unwrap(), "fine");
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_burst_of_misses_builds_once() {
        let c = Arc::new(FeedCache::default());
        let builds = Arc::new(AtomicUsize::new(0));
        let mut tasks = Vec::new();
        for _ in 0..16 {
            let (c, builds) = (c.clone(), builds.clone());
            tasks.push(tokio::spawn(async move {
                c.get_or_build::<(), _, _>(
                    || 7,
                    Duration::from_secs(3600),
                    || async {
                        builds.fetch_add(1, Ordering::SeqCst);
                        tokio::time::sleep(Duration::from_millis(20)).await;
                        Ok("one".into())
                    },
                )
                .await
                .unwrap()
            }));
        }
        for t in tasks {
            assert_eq!(&*t.await.unwrap(), "one");
        }
        assert_eq!(builds.load(Ordering::SeqCst), 1);
    }
}
