//! The benchmark's baseline: the same bytes over one plain TLS stream, with the same
//! certificates and both ends authenticated as the bridge's links are (rustls, the TLS library
//! Zenoh's TLS link uses), but with no batching, acknowledgement or credit. The sink listens in
//! the learner host's namespace, the source runs in an actor host's; what the bench divides the
//! bridge's rate by is the source's bytes over the time from its first byte to the sink's
//! receipt of the last.

use std::io::{BufReader, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use rustls::pki_types::{CertificateDer, PrivateKeyDer, ServerName};
use rustls::server::WebPkiClientVerifier;
use rustls::{ClientConfig, ClientConnection, RootCertStore, ServerConfig, ServerConnection};
use serde_json::{json, Value};

use crate::link::TlsFiles;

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
pub fn sink(listen: &str, tls: &TlsFiles) -> Result<Value> {
    let verifier = WebPkiClientVerifier::builder_with_provider(roots(tls)?, provider())
        .build()
        .context("the client-certificate verifier")?;
    let config = ServerConfig::builder_with_provider(provider())
        .with_safe_default_protocol_versions()?
        .with_client_cert_verifier(verifier)
        .with_single_cert(
            read_certificates(&tls.certificate)?,
            read_key(&tls.private_key)?,
        )
        .context("the server certificate")?;
    let listener = TcpListener::bind(listen).with_context(|| format!("binding {listen}"))?;
    println!(
        "{}",
        json!({"ready": true, "listen": listener.local_addr()?.to_string()})
    );
    std::io::stdout().flush()?;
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
    Ok(json!({"role": "tls-sink", "received": received}))
}

/// Connects to the sink at `addr` (its certificate must name `server_name`), sends `messages`
/// length-prefixed and over and over in writes of `chunk_bytes` until `bytes` have gone, and
/// waits for the sink's count.
pub fn source(
    addr: &str,
    server_name: &str,
    tls: &TlsFiles,
    messages: &[Vec<u8>],
    bytes: u64,
    chunk_bytes: usize,
) -> Result<Value> {
    let config = ClientConfig::builder_with_provider(provider())
        .with_safe_default_protocol_versions()?
        .with_root_certificates(roots(tls)?)
        .with_client_auth_cert(
            read_certificates(&tls.certificate)?,
            read_key(&tls.private_key)?,
        )
        .context("the client certificate")?;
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
    let (mut sent, mut chunk, mut next) = (0u64, Vec::with_capacity(chunk_bytes + (1 << 20)), 0);
    while sent < bytes {
        while chunk.len() < chunk_bytes {
            let m = &messages[next % messages.len()];
            next += 1;
            chunk.extend_from_slice(&(m.len() as u32).to_le_bytes());
            chunk.extend_from_slice(m);
        }
        stream.write_all(&chunk)?;
        sent += chunk.len() as u64;
        chunk.clear();
    }
    stream.flush()?;
    stream.conn.send_close_notify();
    stream.flush()?;
    let mut count = [0u8; 8];
    stream
        .read_exact(&mut count)
        .context("the sink's byte count")?;
    let seconds = started.elapsed().as_secs_f64();
    let received = u64::from_le_bytes(count);
    if received != sent {
        bail!("the sink received {received} bytes of the {sent} sent");
    }
    Ok(json!({"role": "tls-source", "bytes": sent, "seconds": seconds}))
}
