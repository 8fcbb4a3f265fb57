//! The Prometheus endpoint every process serves: `GET /metrics` (text exposition format) and
//! `GET /healthz`. A deliberately small HTTP/1.1 responder on a tokio listener: scrapes are rare
//! and tiny, and a full HTTP stack would double the build for two routes.
//!
//! Metric names follow Prometheus conventions (SPEC §6): base units, counters end in `_total`,
//! labels only from bounded sets (model names, rejection reasons).

use std::net::SocketAddr;

use prometheus::{
    Encoder, Histogram, HistogramOpts, HistogramVec, IntCounter, IntCounterVec, IntGauge, IntGaugeVec, Opts,
    Registry, TextEncoder,
};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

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
    tokio::spawn(async move {
        loop {
            let Ok((mut stream, _)) = listener.accept().await else { continue };
            let set = set.clone();
            tokio::spawn(async move {
                let mut buf = vec![0u8; 2048];
                let mut len = 0;
                // read the request head (we need only the request line), bounded in size and time
                let read = tokio::time::timeout(std::time::Duration::from_secs(5), async {
                    while len < buf.len() {
                        let n = stream.read(&mut buf[len..]).await?;
                        if n == 0 {
                            break;
                        }
                        len += n;
                        if buf[..len].windows(4).any(|w| w == b"\r\n\r\n") {
                            break;
                        }
                    }
                    Ok::<_, std::io::Error>(())
                })
                .await;
                if !matches!(read, Ok(Ok(()))) {
                    return;
                }
                let head = String::from_utf8_lossy(&buf[..len]);
                let mut parts = head.split_whitespace();
                let (method, path) = (parts.next().unwrap_or(""), parts.next().unwrap_or(""));
                let (status, ctype, body) = match (method, path) {
                    ("GET", "/metrics") => ("200 OK", "text/plain; version=0.0.4", set.render()),
                    ("GET", "/healthz") => ("200 OK", "text/plain", b"ok\n".to_vec()),
                    ("GET", _) => ("404 Not Found", "text/plain", b"try /metrics or /healthz\n".to_vec()),
                    _ => ("405 Method Not Allowed", "text/plain", b"GET only\n".to_vec()),
                };
                let header = format!(
                    "HTTP/1.1 {status}\r\nContent-Type: {ctype}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
                    body.len()
                );
                let _ = stream.write_all(header.as_bytes()).await;
                let _ = stream.write_all(&body).await;
                let _ = stream.shutdown().await;
            });
        }
    });
    Ok(bound)
}

/// Resident set size of this process in bytes (Linux `/proc/self/statm`), 0 where unknown.
pub fn rss_bytes() -> u64 {
    let page = unsafe { libc::sysconf(libc::_SC_PAGESIZE) }.max(1) as u64;
    std::fs::read_to_string("/proc/self/statm")
        .ok()
        .and_then(|s| s.split_whitespace().nth(1).and_then(|v| v.parse::<u64>().ok()))
        .map_or(0, |pages| pages * page)
}
