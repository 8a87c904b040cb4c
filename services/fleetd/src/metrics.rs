//! Request metrics in Prometheus text format: requests and latencies by route
//! and status, kept per process (each replica is scraped on its own). Fleet
//! gauges (rentals by state, SoC) are read from the database at scrape time.

use std::collections::BTreeMap;
use std::fmt::Write;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

/// Latency bucket bounds, s.
const BUCKETS_S: [f64; 12] = [
    0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 5.0, 30.0,
];

#[derive(Debug, Default, Clone)]
struct Series {
    count: u64,
    sum_s: f64,
    buckets: [u64; BUCKETS_S.len()],
}

/// Per-process request metrics.
#[derive(Debug, Default)]
pub struct Metrics {
    requests: Mutex<BTreeMap<(String, String, u16), u64>>,
    latency: Mutex<BTreeMap<(String, String), Series>>,
    /// Plans whose request was gone before they finished (timed out or hung
    /// up): each one was stopped part-way ([`crate::http::planner`]).
    plans_abandoned: AtomicU64,
}

impl Metrics {
    /// Count one request.
    pub fn observe(&self, method: &str, route: &str, status: u16, seconds: f64) {
        *self
            .requests
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .entry((method.to_owned(), route.to_owned(), status))
            .or_default() += 1;
        let mut lat = self.latency.lock().unwrap_or_else(|e| e.into_inner());
        let s = lat
            .entry((method.to_owned(), route.to_owned()))
            .or_default();
        s.count += 1;
        s.sum_s += seconds;
        for (i, b) in BUCKETS_S.iter().enumerate() {
            if seconds <= *b {
                s.buckets[i] += 1;
            }
        }
    }

    /// Count a plan whose request was gone before it finished.
    pub fn plan_abandoned(&self) {
        self.plans_abandoned.fetch_add(1, Ordering::Relaxed);
    }

    /// The request metrics in Prometheus text format.
    pub fn render(&self, out: &mut String) {
        out.push_str(
            "# HELP fleetd_plans_abandoned_total Plans stopped part-way because their request \
             timed out or its client hung up.\n# TYPE fleetd_plans_abandoned_total counter\n",
        );
        let _ = writeln!(
            out,
            "fleetd_plans_abandoned_total {}",
            self.plans_abandoned.load(Ordering::Relaxed)
        );
        out.push_str(
            "# HELP fleetd_http_requests_total HTTP requests by method, route and status.\n",
        );
        out.push_str("# TYPE fleetd_http_requests_total counter\n");
        for ((m, r, s), n) in self
            .requests
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
        {
            let _ = writeln!(
                out,
                "fleetd_http_requests_total{{method=\"{m}\",route=\"{r}\",status=\"{s}\"}} {n}"
            );
        }
        out.push_str("# HELP fleetd_http_request_duration_seconds HTTP request latency by method and route.\n");
        out.push_str("# TYPE fleetd_http_request_duration_seconds histogram\n");
        for ((m, r), s) in self
            .latency
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
        {
            for (i, b) in BUCKETS_S.iter().enumerate() {
                let _ = writeln!(
                    out,
                    "fleetd_http_request_duration_seconds_bucket{{method=\"{m}\",route=\"{r}\",le=\"{b}\"}} {}",
                    s.buckets[i]
                );
            }
            let _ = writeln!(
                out,
                "fleetd_http_request_duration_seconds_bucket{{method=\"{m}\",route=\"{r}\",le=\"+Inf\"}} {}",
                s.count
            );
            let _ = writeln!(
                out,
                "fleetd_http_request_duration_seconds_sum{{method=\"{m}\",route=\"{r}\"}} {}",
                s.sum_s
            );
            let _ = writeln!(
                out,
                "fleetd_http_request_duration_seconds_count{{method=\"{m}\",route=\"{r}\"}} {}",
                s.count
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn renders_counters_and_cumulative_buckets() {
        let m = Metrics::default();
        m.observe("GET", "/healthz", 200, 0.002);
        m.observe("GET", "/healthz", 200, 0.2);
        let mut s = String::new();
        m.render(&mut s);
        assert!(s.contains(
            "fleetd_http_requests_total{method=\"GET\",route=\"/healthz\",status=\"200\"} 2"
        ));
        assert!(s.contains("le=\"0.0025\"} 1"));
        assert!(s.contains("le=\"+Inf\"} 2"));
    }
}
