//! The Prometheus endpoint every OPG process serves: `GET /metrics` in the text exposition
//! format, on loopback by default, from a small tokio runtime on its own thread so the process's
//! own loop (a sync iceoryx2 loop, say) is never involved.

use std::net::SocketAddr;

use prometheus::core::Collector;
use prometheus::{Encoder, Registry, TextEncoder};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// A running endpoint.
#[derive(Debug)]
pub struct MetricsEndpoint {
    /// The address it listens on (the real port when 0 was asked for).
    pub addr: SocketAddr,
    _thread: std::thread::JoinHandle<()>,
}

/// Longest request head read, bytes: a scrape request is a few hundred.
const MAX_REQUEST: usize = 8192;

/// Binds `addr` and serves `registry` until the process exits.
pub fn serve(addr: &str, registry: Registry) -> std::io::Result<MetricsEndpoint> {
    let std_listener = std::net::TcpListener::bind(addr)?;
    std_listener.set_nonblocking(true)?;
    let bound = std_listener.local_addr()?;
    let thread = crate::spawn_on_own_runtime("metrics-http", move || async move {
        let listener = tokio::net::TcpListener::from_std(std_listener).expect("listener");
        loop {
            let Ok((stream, _)) = listener.accept().await else {
                continue;
            };
            let registry = registry.clone();
            tokio::spawn(async move {
                let _ = respond(stream, &registry).await;
            });
        }
    })?;
    Ok(MetricsEndpoint {
        addr: bound,
        _thread: thread,
    })
}

async fn respond(mut stream: tokio::net::TcpStream, registry: &Registry) -> std::io::Result<()> {
    let mut buf = vec![0u8; MAX_REQUEST];
    let mut len = 0;
    // Read until the end of the request head (or the limit).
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
    let head = String::from_utf8_lossy(&buf[..len]);
    let mut parts = head.split_whitespace();
    let (method, path) = (parts.next().unwrap_or(""), parts.next().unwrap_or(""));
    let (status, content_type, body) =
        if method == "GET" && (path == "/metrics" || path.starts_with("/metrics?")) {
            let mut body = Vec::new();
            let encoder = TextEncoder::new();
            encoder
                .encode(&registry.gather(), &mut body)
                .map_err(std::io::Error::other)?;
            ("200 OK", encoder.format_type().to_string(), body)
        } else {
            (
                "404 Not Found",
                "text/plain".to_string(),
                b"try /metrics\n".to_vec(),
            )
        };
    let header = format!(
        "HTTP/1.1 {status}\r\nContent-Type: {content_type}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        body.len()
    );
    stream.write_all(header.as_bytes()).await?;
    stream.write_all(&body).await?;
    stream.shutdown().await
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
}
