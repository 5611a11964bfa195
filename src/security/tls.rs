//! TLS for both listeners (rustls, ring provider), optionally requiring client
//! certificates, with certificates swapped in place on reload.
//!
//! graspd accepts TCP itself and runs each handshake in its own task (with a
//! timeout), so a slow or hostile client never holds up the accept loop; the
//! finished streams go to the transports through a channel. The acceptor is
//! read per connection, so a reload applies to the next connection and leaves
//! open ones alone.

use std::io;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, RwLock};
use std::time::Duration;

use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, PrivateKeyDer};
use rustls::server::WebPkiClientVerifier;
use rustls::{RootCertStore, ServerConfig};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::mpsc;
use tokio_rustls::server::TlsStream;
use tokio_rustls::TlsAcceptor;

use crate::error::{Error, Result};

/// A client that has not finished its handshake by then is dropped.
const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(10);

#[derive(Clone, Debug)]
pub struct TlsFiles {
    pub cert: PathBuf,
    pub key: PathBuf,
    pub client_ca: Option<PathBuf>,
}

impl TlsFiles {
    pub fn paths(&self) -> Vec<PathBuf> {
        let mut v = vec![self.cert.clone(), self.key.clone()];
        v.extend(self.client_ca.clone());
        v
    }
}

fn pem_err(path: &Path, what: &str, e: impl std::fmt::Display) -> Error {
    Error::Config(format!("{}: {what}: {e}", path.display()))
}

fn certs(path: &Path) -> Result<Vec<CertificateDer<'static>>> {
    let certs = CertificateDer::pem_file_iter(path)
        .map_err(|e| pem_err(path, "reading certificates", e))?
        .collect::<std::result::Result<Vec<_>, _>>()
        .map_err(|e| pem_err(path, "parsing certificates", e))?;
    if certs.is_empty() {
        return Err(pem_err(
            path,
            "certificates",
            "no CERTIFICATE block in the file",
        ));
    }
    Ok(certs)
}

/// A rustls server config from the PEM files, offering `alpn`.
pub fn server_config(files: &TlsFiles, alpn: &[&[u8]]) -> Result<ServerConfig> {
    // ring rather than aws-lc-rs keeps the build free of cmake and nasm; its
    // provider is deprecated only for lacking post-quantum key exchange
    // (docs/security.md says so).
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let chain = certs(&files.cert)?;
    let key = PrivateKeyDer::from_pem_file(&files.key)
        .map_err(|e| pem_err(&files.key, "reading the private key", e))?;
    let builder = ServerConfig::builder_with_provider(provider.clone())
        .with_safe_default_protocol_versions()
        .map_err(|e| Error::Config(format!("TLS protocol versions: {e}")))?;
    let builder = match &files.client_ca {
        None => builder.with_no_client_auth(),
        Some(ca) => {
            let mut roots = RootCertStore::empty();
            for c in certs(ca)? {
                roots
                    .add(c)
                    .map_err(|e| pem_err(ca, "client CA certificate", e))?;
            }
            let verifier = WebPkiClientVerifier::builder_with_provider(Arc::new(roots), provider)
                .build()
                .map_err(|e| pem_err(ca, "client certificate verifier", e))?;
            builder.with_client_cert_verifier(verifier)
        }
    };
    let mut cfg = builder
        .with_single_cert(chain, key)
        .map_err(|e| pem_err(&files.cert, "certificate and key", e))?;
    cfg.alpn_protocols = alpn.iter().map(|p| p.to_vec()).collect();
    Ok(cfg)
}

/// gRPC needs HTTP/2 (and gRPC clients insist on ALPN h2); the HTTP front end
/// speaks HTTP/1.1.
const GRPC_ALPN: &[&[u8]] = &[b"h2"];
const HTTP_ALPN: &[&[u8]] = &[b"http/1.1"];

/// The current acceptors of both listeners.
pub struct TlsAcceptors {
    files: TlsFiles,
    grpc: RwLock<TlsAcceptor>,
    http: RwLock<TlsAcceptor>,
}

#[derive(Clone, Copy, Debug)]
pub enum Front {
    Grpc,
    Http,
}

impl TlsAcceptors {
    pub fn load(files: TlsFiles) -> Result<TlsAcceptors> {
        let (g, h) = Self::build(&files)?;
        Ok(TlsAcceptors {
            files,
            grpc: RwLock::new(g),
            http: RwLock::new(h),
        })
    }

    fn build(files: &TlsFiles) -> Result<(TlsAcceptor, TlsAcceptor)> {
        let g = server_config(files, GRPC_ALPN)?;
        let h = server_config(files, HTTP_ALPN)?;
        Ok((
            TlsAcceptor::from(Arc::new(g)),
            TlsAcceptor::from(Arc::new(h)),
        ))
    }

    /// Re-reads the files; on any error the old certificates stay in use.
    pub fn reload(&self) -> Result<()> {
        let (g, h) = Self::build(&self.files)?;
        *self.grpc.write().unwrap_or_else(|p| p.into_inner()) = g;
        *self.http.write().unwrap_or_else(|p| p.into_inner()) = h;
        Ok(())
    }

    pub fn files(&self) -> &TlsFiles {
        &self.files
    }

    fn acceptor(&self, front: Front) -> TlsAcceptor {
        let lock = match front {
            Front::Grpc => &self.grpc,
            Front::Http => &self.http,
        };
        lock.read().unwrap_or_else(|p| p.into_inner()).clone()
    }
}

pub type TlsConn = (TlsStream<TcpStream>, SocketAddr);

/// Accepts on `listener` and hands over connections whose handshake finished;
/// stops when the receiver is dropped.
pub fn incoming(
    listener: TcpListener,
    acceptors: Arc<TlsAcceptors>,
    front: Front,
) -> mpsc::Receiver<TlsConn> {
    let (tx, rx) = mpsc::channel::<TlsConn>(64);
    tokio::spawn(async move {
        loop {
            let (tcp, peer) = tokio::select! {
                r = listener.accept() => match r {
                    Ok(c) => c,
                    Err(e) => {
                        // EMFILE and the like: back off instead of spinning.
                        tracing::warn!(error = %e, "accept failed");
                        tokio::time::sleep(Duration::from_millis(50)).await;
                        continue;
                    }
                },
                _ = tx.closed() => return,
            };
            let _ = tcp.set_nodelay(true);
            let (acceptor, tx) = (acceptors.acceptor(front), tx.clone());
            tokio::spawn(async move {
                match tokio::time::timeout(HANDSHAKE_TIMEOUT, acceptor.accept(tcp)).await {
                    Ok(Ok(tls)) => {
                        let _ = tx.send((tls, peer)).await;
                    }
                    Ok(Err(e)) => {
                        tracing::info!(%peer, ?front, error = %e, "TLS handshake failed")
                    }
                    Err(_) => tracing::info!(%peer, ?front, "TLS handshake timed out"),
                }
            });
        }
    });
    rx
}

/// The HTTP front end's listener over [`incoming`] (axum's accept interface).
pub struct TlsListener {
    pub rx: mpsc::Receiver<TlsConn>,
    pub local: SocketAddr,
}

impl axum::serve::Listener for TlsListener {
    type Io = TlsStream<TcpStream>;
    type Addr = SocketAddr;

    async fn accept(&mut self) -> (Self::Io, Self::Addr) {
        match self.rx.recv().await {
            Some(c) => c,
            // The acceptor task only ends with the process; wait for shutdown.
            None => std::future::pending().await,
        }
    }

    fn local_addr(&self) -> io::Result<SocketAddr> {
        Ok(self.local)
    }
}
