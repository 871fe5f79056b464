//! Prometheus text metrics: request counts and latency histograms by route, requests in flight
//! and waiting for a heavy slot, the build, plus gauges the state supplies (takes, frames, index
//! size, resident memory). Hand-rolled: a few counters behind one mutex, two atomics.
//!
//! The label set is closed, so no request can grow the exposition: a method outside the
//! standard nine is counted as `OTHER`, a path that matches no route as `unmatched` (the
//! caller passes the route pattern, never the raw path), and a status outside 100..=599 as 0.

use std::collections::BTreeMap;
use std::fmt::Write;
use std::sync::atomic::{AtomicI64, Ordering};
use std::sync::Mutex;

/// Latency histogram bucket bounds, seconds.
const BUCKETS: [f64; 12] = [
    0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 5.0,
];

#[derive(Default)]
struct Histogram {
    counts: [u64; BUCKETS.len()],
    count: u64,
    sum: f64,
}

/// The service's request counts, latency histograms and in-flight count.
#[derive(Default)]
pub struct Metrics {
    inner: Mutex<Inner>,
    /// Requests between the metrics middleware's entry and their answer.
    in_flight: AtomicI64,
    /// Heavy requests waiting for a slot (`server.max_heavy_requests`).
    heavy_waiting: AtomicI64,
}

/// Counts one unit in a gauge while alive (also when the request's future is dropped, e.g. a
/// client that went away).
pub struct Held<'a>(&'a AtomicI64);

impl Drop for Held<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::Relaxed);
    }
}

#[derive(Default)]
struct Inner {
    requests: BTreeMap<(String, String, u16), u64>,
    latency: BTreeMap<(String, String), Histogram>,
}

/// The methods counted under their own name; any other is `OTHER`.
pub const METHODS: [&str; 9] = [
    "GET", "HEAD", "POST", "PUT", "DELETE", "PATCH", "OPTIONS", "CONNECT", "TRACE",
];

/// `method` if it is one of [`METHODS`], else `OTHER`.
pub fn method_label(method: &str) -> &'static str {
    METHODS
        .iter()
        .find(|m| **m == method)
        .copied()
        .unwrap_or("OTHER")
}

/// Longest route label kept; a longer one (never a route pattern) is `unmatched`.
const MAX_ROUTE_LABEL: usize = 64;

impl Metrics {
    /// A request in flight until the guard is dropped.
    pub fn in_flight(&self) -> Held<'_> {
        self.in_flight.fetch_add(1, Ordering::Relaxed);
        Held(&self.in_flight)
    }

    /// A heavy request waiting for a slot until the guard is dropped.
    pub fn waiting_for_slot(&self) -> Held<'_> {
        self.heavy_waiting.fetch_add(1, Ordering::Relaxed);
        Held(&self.heavy_waiting)
    }

    /// Counts one request. `route` must come from a closed set (the route patterns and
    /// `unmatched`); anything unlike a pattern is folded into `unmatched` all the same.
    pub fn record(&self, method: &str, route: &str, status: u16, seconds: f64) {
        let method = method_label(method);
        let route = if route.len() <= MAX_ROUTE_LABEL
            && route
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b"/{}_-.*".contains(&b))
        {
            route
        } else {
            "unmatched"
        };
        let status = if (100..=599).contains(&status) {
            status
        } else {
            0
        };
        let mut g = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        *g.requests
            .entry((method.to_string(), route.to_string(), status))
            .or_default() += 1;
        let h = g
            .latency
            .entry((method.to_string(), route.to_string()))
            .or_default();
        h.count += 1;
        h.sum += seconds;
        for (c, &b) in h.counts.iter_mut().zip(&BUCKETS) {
            if seconds <= b {
                *c += 1;
            }
        }
    }

    /// The exposition text, with `gauges` (name, help, value) appended.
    pub fn render(&self, gauges: &[(&str, &str, f64)]) -> String {
        let g = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        let mut out = String::new();
        out.push_str(
            "# HELP mocapdb_http_requests_total HTTP requests by method, route and status.\n",
        );
        out.push_str("# TYPE mocapdb_http_requests_total counter\n");
        for ((m, r, s), n) in &g.requests {
            let _ = writeln!(
                out,
                "mocapdb_http_requests_total{{method=\"{m}\",route=\"{r}\",status=\"{s}\"}} {n}"
            );
        }
        out.push_str("# HELP mocapdb_http_request_duration_seconds HTTP request latency.\n");
        out.push_str("# TYPE mocapdb_http_request_duration_seconds histogram\n");
        for ((m, r), h) in &g.latency {
            let labels = format!("method=\"{m}\",route=\"{r}\"");
            for (c, b) in h.counts.iter().zip(&BUCKETS) {
                let _ = writeln!(
                    out,
                    "mocapdb_http_request_duration_seconds_bucket{{{labels},le=\"{b}\"}} {c}"
                );
            }
            let _ = writeln!(
                out,
                "mocapdb_http_request_duration_seconds_bucket{{{labels},le=\"+Inf\"}} {}",
                h.count
            );
            let _ = writeln!(
                out,
                "mocapdb_http_request_duration_seconds_sum{{{labels}}} {}",
                h.sum
            );
            let _ = writeln!(
                out,
                "mocapdb_http_request_duration_seconds_count{{{labels}}} {}",
                h.count
            );
        }
        let own = [
            (
                "mocapdb_http_requests_in_flight",
                "HTTP requests being answered (this one included).",
                self.in_flight.load(Ordering::Relaxed) as f64,
            ),
            (
                "mocapdb_heavy_queue_length",
                "Heavy requests waiting for a slot (server.max_heavy_requests).",
                self.heavy_waiting.load(Ordering::Relaxed) as f64,
            ),
        ];
        for (name, help, v) in own.iter().chain(gauges) {
            let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} gauge\n{name} {v}");
        }
        let _ =
            writeln!(
            out,
            "# HELP mocapdb_build_info The running build (always 1).\n# TYPE mocapdb_build_info \
             gauge\nmocapdb_build_info{{version=\"{}\",profile=\"{}\"}} 1",
            env!("CARGO_PKG_VERSION"),
            if cfg!(debug_assertions) { "debug" } else { "release" }
        );
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_methods_and_odd_routes_fold_into_one_label_each() {
        let m = Metrics::default();
        for i in 0..1000 {
            m.record(&format!("M{i}"), "/v1/takes", 200, 0.001);
            m.record("GET", &format!("/v1/takes/{i} x"), 404, 0.001);
        }
        m.record("GET", "/v1/takes/{id}", 200, 0.001);
        let text = m.render(&[]);
        assert!(text.contains("method=\"OTHER\",route=\"/v1/takes\",status=\"200\"} 1000"));
        assert!(text.contains("method=\"GET\",route=\"unmatched\",status=\"404\"} 1000"));
        assert!(text.contains("route=\"/v1/takes/{id}\""));
        assert_eq!(text.matches("mocapdb_http_requests_total{").count(), 3);
        assert_eq!(method_label("DELETE"), "DELETE");
        assert!(
            text.contains("\nmocapdb_http_requests_in_flight 0\n"),
            "{text}"
        );
        {
            let _a = m.in_flight();
            let _b = m.waiting_for_slot();
            let _c = m.waiting_for_slot();
            let t = m.render(&[]);
            assert!(t.contains("\nmocapdb_http_requests_in_flight 1\n"), "{t}");
            assert!(t.contains("\nmocapdb_heavy_queue_length 2\n"), "{t}");
        }
        let t = m.render(&[]);
        assert!(t.contains("\nmocapdb_heavy_queue_length 0\n"), "{t}");
        assert!(t.contains("mocapdb_build_info{version=\""), "{t}");
        assert_eq!(method_label("get"), "OTHER");
    }
}
