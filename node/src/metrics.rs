//! The Prometheus endpoint every process serves: `GET /metrics` (text exposition format) and
//! `GET /healthz`, served by axum (HTTP/1.1 only) on the process's tokio runtime.
//!
//! Metric names follow Prometheus conventions (SPEC §6): base units, counters end in `_total`,
//! labels only from bounded sets (model names, rejection reasons).

use std::net::SocketAddr;

use axum::Router;
use axum::extract::State;
use axum::http::{StatusCode, header};
use axum::response::IntoResponse;
use axum::routing::get;
use prometheus::{
    Encoder, Histogram, HistogramOpts, HistogramVec, IntCounter, IntCounterVec, IntGauge, IntGaugeVec, Opts,
    Registry, TextEncoder,
};

/// A registry plus constructors that register as they build (names get the `mindbridge_` prefix).
#[derive(Clone)]
pub struct MetricSet {
    pub registry: Registry,
}

impl MetricSet {
    /// A registry with `mindbridge_build_info{version, role} 1`.
    pub fn new(role: &str) -> MetricSet {
        let set = MetricSet { registry: Registry::new() };
        let info = set.gauge_vec("build_info", "Build of this process (value 1)", &["version", "role"]);
        info.with_label_values(&[env!("CARGO_PKG_VERSION"), role]).set(1);
        // what this process's Zenoh refused (counted by the logging layer, process-wide)
        set.register(crate::security::refusals().clone());
        // process_resident_memory_bytes, process_cpu_seconds_total, process_open_fds, ...
        set.registry
            .register(Box::new(prometheus::process_collector::ProcessCollector::for_self()))
            .expect("one process collector per registry");
        set
    }

    fn register<T: prometheus::core::Collector + Clone + 'static>(&self, m: T) -> T {
        self.registry.register(Box::new(m.clone())).expect("metric names are unique per process");
        m
    }

    pub fn counter(&self, name: &str, help: &str) -> IntCounter {
        self.register(IntCounter::with_opts(Opts::new(format!("mindbridge_{name}"), help)).unwrap())
    }
    pub fn counter_vec(&self, name: &str, help: &str, labels: &[&str]) -> IntCounterVec {
        self.register(IntCounterVec::new(Opts::new(format!("mindbridge_{name}"), help), labels).unwrap())
    }
    pub fn float_counter_vec(&self, name: &str, help: &str, labels: &[&str]) -> prometheus::CounterVec {
        self.register(
            prometheus::CounterVec::new(Opts::new(format!("mindbridge_{name}"), help), labels).unwrap(),
        )
    }
    pub fn gauge(&self, name: &str, help: &str) -> IntGauge {
        self.register(IntGauge::with_opts(Opts::new(format!("mindbridge_{name}"), help)).unwrap())
    }
    pub fn gauge_vec(&self, name: &str, help: &str, labels: &[&str]) -> IntGaugeVec {
        self.register(IntGaugeVec::new(Opts::new(format!("mindbridge_{name}"), help), labels).unwrap())
    }
    pub fn float_gauge_vec(&self, name: &str, help: &str, labels: &[&str]) -> prometheus::GaugeVec {
        self.register(
            prometheus::GaugeVec::new(Opts::new(format!("mindbridge_{name}"), help), labels).unwrap(),
        )
    }
    pub fn float_gauge(&self, name: &str, help: &str) -> prometheus::Gauge {
        self.register(prometheus::Gauge::with_opts(Opts::new(format!("mindbridge_{name}"), help)).unwrap())
    }
    pub fn histogram(&self, name: &str, help: &str, buckets: Vec<f64>) -> Histogram {
        let opts = HistogramOpts::new(format!("mindbridge_{name}"), help).buckets(buckets);
        self.register(Histogram::with_opts(opts).unwrap())
    }
    pub fn histogram_vec(&self, name: &str, help: &str, labels: &[&str], buckets: Vec<f64>) -> HistogramVec {
        let opts = HistogramOpts::new(format!("mindbridge_{name}"), help).buckets(buckets);
        self.register(HistogramVec::new(opts, labels).unwrap())
    }

    /// The exposition text of every metric.
    pub fn render(&self) -> Vec<u8> {
        let mut buf = Vec::new();
        TextEncoder::new().encode(&self.registry.gather(), &mut buf).expect("text encoding cannot fail");
        buf
    }
}

/// Latency buckets from 50 µs to 5 s.
pub fn latency_buckets() -> Vec<f64> {
    prometheus::exponential_buckets(5e-5, 2.0, 17).unwrap()
}

/// Episode-return buckets spanning the task's range (−20 … 200).
pub fn return_buckets() -> Vec<f64> {
    vec![-20.0, -10.0, -5.0, -2.0, -1.0, 0.0, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 150.0, 200.0]
}

/// Binds `addr` (port 0 = any free port) and serves the set in the background on the current tokio
/// runtime. Returns the bound address, which the caller logs.
pub async fn serve(addr: &str, set: MetricSet) -> anyhow::Result<SocketAddr> {
    let listener = tokio::net::TcpListener::bind(addr).await.map_err(|e| {
        anyhow::anyhow!("binding the metrics endpoint {addr}: {e} (pick another --metrics-addr)")
    })?;
    let bound = listener.local_addr()?;
    let app = Router::new()
        .route("/metrics", get(metrics))
        .route("/healthz", get(|| async { "ok\n" }))
        .fallback(|| async { (StatusCode::NOT_FOUND, "try /metrics or /healthz\n") })
        .with_state(set);
    tokio::spawn(async move {
        if let Err(e) = axum::serve(listener, app).await {
            tracing::error!(%bound, "the metrics endpoint stopped: {e}");
        }
    });
    Ok(bound)
}

async fn metrics(State(set): State<MetricSet>) -> impl IntoResponse {
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], set.render())
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    /// A raw HTTP/1.1 GET, as a scraper sends it; returns the status line, headers and body.
    async fn get(addr: SocketAddr, path: &str) -> (String, String, String) {
        let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
        let req = format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n");
        s.write_all(req.as_bytes()).await.unwrap();
        let mut text = String::new();
        s.read_to_string(&mut text).await.unwrap();
        let (head, body) = text.split_once("\r\n\r\n").expect("a response head");
        let (status, headers) = head.split_once("\r\n").unwrap_or((head, ""));
        (status.into(), headers.to_ascii_lowercase(), body.into())
    }

    #[tokio::test]
    async fn serves_metrics_and_health_and_404_elsewhere() {
        let set = MetricSet::new("test");
        set.counter("probes_total", "Probes").inc_by(3);
        let addr = serve("127.0.0.1:0", set).await.unwrap();
        assert_ne!(addr.port(), 0);

        let (status, headers, body) = get(addr, "/metrics").await;
        assert_eq!(status, "HTTP/1.1 200 OK");
        assert!(headers.contains("content-type: text/plain; version=0.0.4"), "{headers}");
        assert!(body.contains("mindbridge_probes_total 3"), "{body}");
        assert!(body.contains("role=\"test\""), "{body}");

        let (status, _, body) = get(addr, "/healthz").await;
        assert_eq!((status.as_str(), body.as_str()), ("HTTP/1.1 200 OK", "ok\n"));

        let (status, _, body) = get(addr, "/nope").await;
        assert_eq!(status, "HTTP/1.1 404 Not Found");
        assert!(body.contains("/metrics"), "{body}");
    }

    #[tokio::test]
    async fn a_taken_port_is_an_error_that_says_what_to_do() {
        let taken = serve("127.0.0.1:0", MetricSet::new("a")).await.unwrap();
        let err = serve(&taken.to_string(), MetricSet::new("b")).await.unwrap_err().to_string();
        assert!(err.contains("--metrics-addr"), "{err}");
    }
}
