//! The Prometheus endpoint every OPG process serves: `GET /metrics` in the text exposition
//! format, on loopback by default, from a small tokio runtime on its own thread so the process's
//! own loop (a sync iceoryx2 loop, say) is never involved.
//!
//! HTTP is hyper's (HTTP/1.1 with keep-alive), inside limits that keep a misbehaving or hostile
//! local client from taking the process's file descriptors — which iceoryx2 and the snapshot
//! and checkpoint writes need too: at most [`ServerLimits::max_connections`] open at once
//! (further ones wait in the kernel's backlog), a request head must arrive within
//! [`ServerLimits::header_timeout`], and no connection lives longer than
//! [`ServerLimits::connection_lifetime`]. A bind beyond loopback is served, with a warning:
//! the metrics carry a run's layout and progress to anyone who can reach the port.

use std::convert::Infallible;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use bytes::Bytes;
use http_body_util::Full;
use hyper::{Method, Request, Response, StatusCode};
use hyper_util::rt::{TokioIo, TokioTimer};
use prometheus::core::Collector;
use prometheus::{Encoder, Registry, TextEncoder};

/// A running endpoint.
#[derive(Debug)]
pub struct MetricsEndpoint {
    /// The address it listens on (the real port when 0 was asked for).
    pub addr: SocketAddr,
    _thread: std::thread::JoinHandle<()>,
}

/// What one endpoint allows its clients.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServerLimits {
    /// Connections served at once; Prometheus needs one per scraper.
    pub max_connections: usize,
    /// Time a client has to send a whole request head.
    pub header_timeout: Duration,
    /// Longest life of one connection, keep-alive included (a scraper reconnects).
    pub connection_lifetime: Duration,
}

impl Default for ServerLimits {
    fn default() -> Self {
        ServerLimits {
            max_connections: 32,
            header_timeout: Duration::from_secs(5),
            connection_lifetime: Duration::from_secs(120),
        }
    }
}

/// A page served beside `/metrics`: its path and what makes its (text exposition) body.
pub type ExtraPage = (&'static str, Arc<dyn Fn() -> String + Send + Sync>);

/// Binds `addr` and serves `registry` until the process exits, within the default limits.
pub fn serve(addr: &str, registry: Registry) -> std::io::Result<MetricsEndpoint> {
    serve_with(addr, registry, ServerLimits::default())
}

/// [`serve`] within `limits`.
pub fn serve_with(
    addr: &str,
    registry: Registry,
    limits: ServerLimits,
) -> std::io::Result<MetricsEndpoint> {
    serve_pages(addr, registry, limits, Vec::new())
}

/// [`serve_with`], and `pages` beside `/metrics` (the learner host's bridge serves the actor
/// hosts' metrics at `/hosts/metrics`).
pub fn serve_pages(
    addr: &str,
    registry: Registry,
    limits: ServerLimits,
    pages: Vec<ExtraPage>,
) -> std::io::Result<MetricsEndpoint> {
    let std_listener = std::net::TcpListener::bind(addr)?;
    std_listener.set_nonblocking(true)?;
    let bound = std_listener.local_addr()?;
    if let Some(warning) = exposure_warning(bound) {
        tracing::warn!("{warning}");
    }
    let registry = Arc::new(registry);
    let pages = Arc::new(pages);
    let thread = crate::spawn_on_own_runtime("metrics-http", move || async move {
        let listener = tokio::net::TcpListener::from_std(std_listener).expect("listener");
        let permits = Arc::new(tokio::sync::Semaphore::new(limits.max_connections));
        loop {
            // A permit before the accept: past the cap, clients wait in the backlog and
            // hold no descriptor of ours.
            let Ok(permit) = permits.clone().acquire_owned().await else {
                return;
            };
            let Ok((stream, _)) = listener.accept().await else {
                continue;
            };
            let registry = registry.clone();
            let pages = pages.clone();
            tokio::spawn(async move {
                let service = hyper::service::service_fn(move |request| {
                    let registry = registry.clone();
                    let pages = pages.clone();
                    async move { Ok::<_, Infallible>(respond(&request, &registry, &pages)) }
                });
                let connection = hyper::server::conn::http1::Builder::new()
                    .timer(TokioTimer::new())
                    .header_read_timeout(limits.header_timeout)
                    .max_buf_size(MAX_REQUEST_BUFFER)
                    .serve_connection(TokioIo::new(stream), service);
                let _ = tokio::time::timeout(limits.connection_lifetime, connection).await;
                drop(permit);
            });
        }
    })?;
    Ok(MetricsEndpoint {
        addr: bound,
        _thread: thread,
    })
}

/// The warning for an endpoint bound at `addr`: none on loopback.
pub fn exposure_warning(addr: SocketAddr) -> Option<String> {
    (!addr.ip().is_loopback()).then(|| {
        format!(
            "the metrics endpoint listens on {addr}, beyond loopback: anyone who can reach it \
             reads this run's metrics; bind 127.0.0.1 unless a scraper elsewhere needs it"
        )
    })
}

/// Read buffer of one connection, bytes (hyper's smallest allowed; a scrape request is a few
/// hundred bytes, and a longer head is refused).
const MAX_REQUEST_BUFFER: usize = 8192;

fn respond(
    request: &Request<hyper::body::Incoming>,
    registry: &Registry,
    pages: &[ExtraPage],
) -> Response<Full<Bytes>> {
    let text = |status: StatusCode, body: &'static str| {
        let mut r = Response::new(Full::new(Bytes::from_static(body.as_bytes())));
        *r.status_mut() = status;
        r
    };
    let path = request.uri().path();
    let page = pages.iter().find(|(p, _)| *p == path);
    if path != "/metrics" && page.is_none() {
        return text(StatusCode::NOT_FOUND, "try /metrics\n");
    }
    if request.method() != Method::GET && request.method() != Method::HEAD {
        return text(StatusCode::METHOD_NOT_ALLOWED, "GET /metrics\n");
    }
    let encoder = TextEncoder::new();
    if let Some((_, body)) = page {
        let mut r = Response::new(Full::new(Bytes::from(body())));
        if let Ok(v) = hyper::header::HeaderValue::from_str(encoder.format_type()) {
            r.headers_mut().insert(hyper::header::CONTENT_TYPE, v);
        }
        return r;
    }
    let mut body = Vec::new();
    if encoder.encode(&registry.gather(), &mut body).is_err() {
        return text(
            StatusCode::INTERNAL_SERVER_ERROR,
            "metrics did not encode\n",
        );
    }
    let mut r = Response::new(Full::new(Bytes::from(body)));
    if let Ok(v) = hyper::header::HeaderValue::from_str(encoder.format_type()) {
        r.headers_mut().insert(hyper::header::CONTENT_TYPE, v);
    }
    r
}

/// Fetches a URL path from a local endpoint with a plain HTTP/1.1 GET (for tests and tools).
pub fn http_get(addr: SocketAddr, path: &str) -> std::io::Result<String> {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(addr)?;
    s.set_read_timeout(Some(std::time::Duration::from_secs(10)))?;
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )?;
    let mut out = String::new();
    s.read_to_string(&mut out)?;
    Ok(out)
}

/// Registers a freshly built metric in `registry` and returns it. Metric definitions are
/// static, so an invalid name or a duplicate is a bug and panics with the metric's error.
pub fn register<M: Collector + Clone + 'static>(
    registry: &Registry,
    metric: prometheus::Result<M>,
) -> M {
    let m = metric.expect("valid metric");
    registry
        .register(Box::new(m.clone()))
        .expect("unique metric");
    m
}

/// Registers an integer counter with one label, its series for each of `values` present (at 0)
/// from the start, so that a scrape shows every series before the first count.
pub fn counter_by_label(
    registry: &Registry,
    (name, help): (&str, &str),
    label: &str,
    values: &[&str],
) -> prometheus::IntCounterVec {
    let counter = register(
        registry,
        prometheus::IntCounterVec::new(prometheus::Opts::new(name, help), &[label]),
    );
    for v in values {
        counter.with_label_values(&[v]);
    }
    counter
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn serves_registered_metrics_on_loopback() {
        let registry = Registry::new();
        let counter = prometheus::IntCounter::new("opg_test_total", "a test counter").unwrap();
        registry.register(Box::new(counter.clone())).unwrap();
        counter.inc_by(7);
        let endpoint = serve("127.0.0.1:0", registry).unwrap();
        assert!(endpoint.addr.ip().is_loopback());
        let reply = http_get(endpoint.addr, "/metrics").unwrap();
        assert!(reply.starts_with("HTTP/1.1 200"), "{reply}");
        assert!(reply.contains("opg_test_total 7"), "{reply}");
        assert!(http_get(endpoint.addr, "/other")
            .unwrap()
            .starts_with("HTTP/1.1 404"));
    }

    #[test]
    fn idle_and_slow_clients_are_capped_and_timed_out_while_scrapes_go_on() {
        use std::io::{Read, Write};
        use std::net::TcpStream;
        let limits = ServerLimits {
            max_connections: 4,
            header_timeout: Duration::from_secs(1),
            connection_lifetime: Duration::from_secs(30),
        };
        let endpoint = serve_with("127.0.0.1:0", Registry::new(), limits).unwrap();
        // Twelve clients connect and say nothing: the server holds at most four of them (the
        // kernel keeps the others in the backlog, on no descriptor of the process).
        let idle: Vec<TcpStream> = (0..12)
            .map(|_| TcpStream::connect(endpoint.addr).unwrap())
            .collect();
        std::thread::sleep(Duration::from_millis(500));
        let held = accepted_sockets(endpoint.addr.port());
        assert_eq!(held, 4, "descriptors the server holds for 12 idle clients");
        // Each is closed at the head timeout, four at a time; then a scrape is answered.
        let started = std::time::Instant::now();
        let reply = http_get(endpoint.addr, "/metrics").unwrap();
        assert!(reply.starts_with("HTTP/1.1 200"), "{reply}");
        assert!(
            started.elapsed() < Duration::from_secs(9),
            "{:?}",
            started.elapsed()
        );
        for mut client in idle {
            let mut byte = [0u8; 1];
            client
                .set_read_timeout(Some(Duration::from_secs(5)))
                .unwrap();
            assert!(matches!(client.read(&mut byte), Ok(0) | Err(_)), "closed");
        }
        // A client dripping its request head one byte at a time is cut off at the timeout.
        let mut slow = TcpStream::connect(endpoint.addr).unwrap();
        let started = std::time::Instant::now();
        let cut_off = b"GET /metrics HTTP/1.1\r\nHost: x\r\n".iter().any(|b| {
            std::thread::sleep(Duration::from_millis(200));
            slow.write_all(&[*b]).is_err()
        });
        let mut rest = Vec::new();
        let _ = slow.read_to_end(&mut rest);
        assert!(
            cut_off || !String::from_utf8_lossy(&rest).contains("200 OK"),
            "the slow client was served"
        );
        assert!(started.elapsed() < Duration::from_secs(15));
    }

    /// Descriptors of this process on accepted connections of local `port`: sockets
    /// (`/proc/self/fd`) whose `/proc/net/tcp` row has that local port and is established.
    fn accepted_sockets(port: u16) -> usize {
        let inodes: std::collections::HashSet<String> = std::fs::read_dir("/proc/self/fd")
            .unwrap()
            .filter_map(|e| std::fs::read_link(e.ok()?.path()).ok())
            .filter_map(|l| {
                let l = l.to_string_lossy().into_owned();
                Some(l.strip_prefix("socket:[")?.strip_suffix(']')?.to_string())
            })
            .collect();
        let table = std::fs::read_to_string("/proc/net/tcp").unwrap();
        table
            .lines()
            .skip(1)
            .filter(|row| {
                let f: Vec<&str> = row.split_whitespace().collect();
                let local_port = f[1].rsplit(':').next().unwrap();
                u16::from_str_radix(local_port, 16) == Ok(port)
                    && f[3] == "01" // ESTABLISHED
                    && inodes.contains(f[9])
            })
            .count()
    }

    #[test]
    fn a_bind_beyond_loopback_is_warned_about() {
        assert_eq!(exposure_warning("127.0.0.1:9000".parse().unwrap()), None);
        assert_eq!(exposure_warning("[::1]:9000".parse().unwrap()), None);
        let w = exposure_warning("0.0.0.0:9000".parse().unwrap()).unwrap();
        assert!(
            w.contains("0.0.0.0:9000") && w.contains("beyond loopback"),
            "{w}"
        );
    }
}
