//! The benchmark's baselines: the same bytes over one plain mutually authenticated stream, with
//! the same certificates and both ends authenticated as the bridge's links are, but with no
//! batching, acknowledgement or credit — once over TLS 1.3 on TCP (rustls, the TLS library
//! Zenoh's links use), and once over QUIC (quinn, the QUIC library Zenoh's QUIC link uses, one
//! stream, TLS 1.3 inside as in the bridge's links). The sink listens in the learner host's
//! namespace, the source runs in an actor host's; what the bench divides the bridge's rate by is
//! the source's bytes over the time from its first byte to the sink's receipt of the last.

use std::io::{BufReader, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use rustls::pki_types::{CertificateDer, PrivateKeyDer, ServerName};
use rustls::server::WebPkiClientVerifier;
use rustls::{ClientConfig, ClientConnection, RootCertStore, ServerConfig, ServerConnection};
use serde_json::{json, Value};

use crate::link::TlsFiles;

/// What carries a baseline's bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Transport {
    /// TLS 1.3 over TCP.
    Tcp,
    /// QUIC (TLS 1.3 inside), one stream.
    Quic,
}

impl Transport {
    /// Its name in the report.
    pub fn name(self) -> &'static str {
        match self {
            Transport::Tcp => "tcp",
            Transport::Quic => "quic",
        }
    }
}

/// The provider Zenoh 1.10's TLS link builds (ring's defaults), so that the baseline runs
/// the same ciphers as the bridge; rustls 0.23.48 deprecated it for lacking post-quantum key
/// exchange, which Zenoh's links lack too.
#[allow(deprecated)]
fn provider() -> Arc<rustls::crypto::CryptoProvider> {
    Arc::new(rustls::crypto::ring::default_provider())
}

fn read_certificates(path: &Path) -> Result<Vec<CertificateDer<'static>>> {
    let file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let certs = rustls_pemfile::certs(&mut BufReader::new(file))
        .collect::<Result<Vec<_>, _>>()
        .with_context(|| format!("reading certificates from {}", path.display()))?;
    if certs.is_empty() {
        bail!("{}: no certificate", path.display());
    }
    Ok(certs)
}

fn read_key(path: &Path) -> Result<PrivateKeyDer<'static>> {
    let file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    rustls_pemfile::private_key(&mut BufReader::new(file))
        .with_context(|| format!("reading the key in {}", path.display()))?
        .with_context(|| format!("{}: no private key", path.display()))
}

fn roots(tls: &TlsFiles) -> Result<Arc<RootCertStore>> {
    let mut roots = RootCertStore::empty();
    for ca in read_certificates(&tls.ca)? {
        roots.add(ca).context("the CA certificate")?;
    }
    Ok(Arc::new(roots))
}

/// Accepts one authenticated connection on `listen`, reads until the source closes its side,
/// answers with the byte count (8 bytes, little-endian). Prints a ready line once listening.
/// The server side: TLS 1.3 (what QUIC requires, and what the TCP baseline negotiates anyway),
/// a client certificate of the same CA required.
fn server_config(tls: &TlsFiles) -> Result<ServerConfig> {
    let verifier = WebPkiClientVerifier::builder_with_provider(roots(tls)?, provider())
        .build()
        .context("the client-certificate verifier")?;
    ServerConfig::builder_with_provider(provider())
        .with_protocol_versions(&[&rustls::version::TLS13])?
        .with_client_cert_verifier(verifier)
        .with_single_cert(
            read_certificates(&tls.certificate)?,
            read_key(&tls.private_key)?,
        )
        .context("the server certificate")
}

/// The client side: TLS 1.3, the server checked against the CA, this host's certificate shown.
fn client_config(tls: &TlsFiles) -> Result<ClientConfig> {
    ClientConfig::builder_with_provider(provider())
        .with_protocol_versions(&[&rustls::version::TLS13])?
        .with_root_certificates(roots(tls)?)
        .with_client_auth_cert(
            read_certificates(&tls.certificate)?,
            read_key(&tls.private_key)?,
        )
        .context("the client certificate")
}

/// Prints the line the bench waits for before it starts the source.
fn say_ready(transport: Transport, at: SocketAddr) -> Result<()> {
    println!(
        "{}",
        json!({"ready": true, "transport": transport.name(), "listen": at.to_string()})
    );
    std::io::stdout().flush()?;
    Ok(())
}

/// Accepts one authenticated connection on `listen` over `transport`, reads until the source
/// closes its side, answers with the byte count (8 bytes, little-endian). Prints a ready line
/// once listening.
pub fn sink(transport: Transport, listen: &str, tls: &TlsFiles) -> Result<Value> {
    match transport {
        Transport::Tcp => tcp_sink(listen, tls),
        Transport::Quic => quic::sink(listen, tls),
    }
}

/// Connects to the sink at `addr` over `transport` (its certificate must name `server_name`),
/// sends `messages` length-prefixed and over and over in writes of `chunk_bytes` until `bytes`
/// have gone, and waits for the sink's count.
pub fn source(
    transport: Transport,
    addr: &str,
    server_name: &str,
    tls: &TlsFiles,
    stream: &MessageStream<'_>,
) -> Result<Value> {
    let (sent, seconds) = match transport {
        Transport::Tcp => tcp_source(addr, server_name, tls, stream)?,
        Transport::Quic => quic::source(addr, server_name, tls, stream)?,
    };
    Ok(json!({"role": "source", "transport": transport.name(), "bytes": sent, "seconds": seconds}))
}

/// What a source sends: the pool of encoded messages, over and over, length-prefixed.
#[derive(Debug)]
pub struct MessageStream<'a> {
    /// The encoded messages.
    pub messages: &'a [Vec<u8>],
    /// Bytes in all.
    pub bytes: u64,
    /// Bytes per write.
    pub chunk_bytes: usize,
}

impl MessageStream<'_> {
    /// The chunks to write, made as they are asked for.
    fn chunks(&self) -> impl Iterator<Item = Vec<u8>> + '_ {
        let (mut sent, mut next) = (0u64, 0);
        std::iter::from_fn(move || {
            if sent >= self.bytes {
                return None;
            }
            let mut chunk = Vec::with_capacity(self.chunk_bytes + (1 << 20));
            while chunk.len() < self.chunk_bytes {
                let m = &self.messages[next % self.messages.len()];
                next += 1;
                chunk.extend_from_slice(&(m.len() as u32).to_le_bytes());
                chunk.extend_from_slice(m);
            }
            sent += chunk.len() as u64;
            Some(chunk)
        })
    }
}

fn tcp_sink(listen: &str, tls: &TlsFiles) -> Result<Value> {
    let config = server_config(tls)?;
    let listener = TcpListener::bind(listen).with_context(|| format!("binding {listen}"))?;
    say_ready(Transport::Tcp, listener.local_addr()?)?;
    let (tcp, _) = listener.accept()?;
    tcp.set_nodelay(true)?;
    let conn = ServerConnection::new(Arc::new(config))?;
    let mut stream = rustls::StreamOwned::new(conn, tcp);
    let mut buf = vec![0u8; 1 << 20];
    let mut received = 0u64;
    loop {
        match stream.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => received += n as u64,
            // The source half-closes with a close_notify; some peers just drop the socket.
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => break,
            Err(e) => return Err(e).context("reading from the source"),
        }
    }
    stream.write_all(&received.to_le_bytes())?;
    stream.flush()?;
    stream.conn.send_close_notify();
    let _ = stream.flush();
    Ok(json!({"role": "sink", "transport": "tcp", "received": received}))
}

fn tcp_source(
    addr: &str,
    server_name: &str,
    tls: &TlsFiles,
    messages: &MessageStream<'_>,
) -> Result<(u64, f64)> {
    let config = client_config(tls)?;
    let name = ServerName::try_from(server_name.to_owned())
        .with_context(|| format!("server name `{server_name}`"))?;
    let tcp = TcpStream::connect(addr).with_context(|| format!("connecting to {addr}"))?;
    tcp.set_nodelay(true)?;
    let conn = ClientConnection::new(Arc::new(config), name)?;
    let mut stream = rustls::StreamOwned::new(conn, tcp);
    // The handshake first, so that the timing covers the bytes only.
    while stream.conn.is_handshaking() {
        stream
            .conn
            .complete_io(&mut stream.sock)
            .context("the TLS handshake")?;
    }
    let started = Instant::now();
    let mut sent = 0u64;
    for chunk in messages.chunks() {
        stream.write_all(&chunk)?;
        sent += chunk.len() as u64;
    }
    stream.flush()?;
    stream.conn.send_close_notify();
    stream.flush()?;
    let mut count = [0u8; 8];
    stream
        .read_exact(&mut count)
        .context("the sink's byte count")?;
    let seconds = started.elapsed().as_secs_f64();
    check_count(u64::from_le_bytes(count), sent)?;
    Ok((sent, seconds))
}

fn check_count(received: u64, sent: u64) -> Result<()> {
    if received != sent {
        bail!("the sink received {received} bytes of the {sent} sent");
    }
    Ok(())
}

/// The QUIC baseline: quinn on a tokio runtime with two workers, as Zenoh runs it; quinn's
/// default transport settings, as Zenoh's QUIC link leaves them.
mod quic {
    use super::*;
    use quinn::crypto::rustls::{QuicClientConfig, QuicServerConfig};

    fn runtime() -> Result<tokio::runtime::Runtime> {
        tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .context("a tokio runtime")
    }

    fn socket_addr(addr: &str) -> Result<SocketAddr> {
        addr.parse()
            .with_context(|| format!("`{addr}` is not an address:port"))
    }

    pub(super) fn sink(listen: &str, tls: &TlsFiles) -> Result<Value> {
        let crypto = QuicServerConfig::try_from(server_config(tls)?)
            .context("a QUIC server configuration")?;
        let config = quinn::ServerConfig::with_crypto(Arc::new(crypto));
        runtime()?.block_on(async {
            let endpoint = quinn::Endpoint::server(config, socket_addr(listen)?)
                .with_context(|| format!("binding {listen}"))?;
            say_ready(Transport::Quic, endpoint.local_addr()?)?;
            let incoming = endpoint.accept().await.context("the endpoint closed")?;
            let conn = incoming.await.context("the QUIC handshake")?;
            let (mut send, mut recv) = conn.accept_bi().await.context("the source's stream")?;
            let mut buf = vec![0u8; 1 << 20];
            let mut received = 0u64;
            while let Some(n) = recv.read(&mut buf).await.context("reading the stream")? {
                received += n as u64;
            }
            send.write_all(&received.to_le_bytes()).await?;
            send.finish()?;
            // The source closes the connection once it has the count.
            conn.closed().await;
            Ok(json!({"role": "sink", "transport": "quic", "received": received}))
        })
    }

    pub(super) fn source(
        addr: &str,
        server_name: &str,
        tls: &TlsFiles,
        messages: &MessageStream<'_>,
    ) -> Result<(u64, f64)> {
        let crypto = QuicClientConfig::try_from(client_config(tls)?)
            .context("a QUIC client configuration")?;
        let config = quinn::ClientConfig::new(Arc::new(crypto));
        let at = socket_addr(addr)?;
        runtime()?.block_on(async {
            let any: SocketAddr = if at.is_ipv4() { "0.0.0.0:0" } else { "[::]:0" }.parse()?;
            let mut endpoint = quinn::Endpoint::client(any)?;
            endpoint.set_default_client_config(config);
            let conn = endpoint
                .connect(at, server_name)?
                .await
                .with_context(|| format!("connecting to {addr}"))?;
            let (mut send, mut recv) = conn.open_bi().await?;
            let started = Instant::now();
            let mut sent = 0u64;
            for chunk in messages.chunks() {
                sent += chunk.len() as u64;
                send.write_chunk(chunk.into())
                    .await
                    .context("writing the stream")?;
            }
            send.finish()?;
            let count = recv.read_to_end(8).await.context("the sink's byte count")?;
            let seconds = started.elapsed().as_secs_f64();
            let count = <[u8; 8]>::try_from(count.as_slice()).context("an 8-byte count")?;
            conn.close(0u32.into(), b"done");
            endpoint.wait_idle().await;
            check_count(u64::from_le_bytes(count), sent)?;
            Ok((sent, seconds))
        })
    }
}
