//! TLS for the operator API (`--api-tls-cert`, `--api-tls-key`): rustls on ring, the
//! certificate read again on SIGHUP so a renewed one (cert-manager, an ACME client)
//! goes into force without a restart.
//!
//! TLS 1.2 and 1.3 with ring's cipher suites and key exchanges (X25519, P-256, P-384;
//! no post-quantum hybrid); ALPN offers HTTP/1.1, the only protocol the server speaks. Client certificates are not asked for: operators
//! authenticate with bearer tokens, which TLS then keeps from the network.

use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use rustls::ServerConfig;
use rustls_pki_types::pem::PemObject;
use rustls_pki_types::{CertificateDer, PrivateKeyDer};
use tokio_rustls::TlsAcceptor;

use crate::live::Live;

/// A certificate or key that cannot be used; the message names the file.
#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    #[error("{}: {message}", path.display())]
    File { path: PathBuf, message: String },
    #[error("--api-tls-cert and --api-tls-key do not make a TLS configuration: {0}")]
    Config(String),
}

/// The API's TLS: the files it came from and the acceptor made from them.
pub struct ApiTls {
    cert: PathBuf,
    key: PathBuf,
    acceptor: Live<TlsAcceptor>,
}

impl fmt::Debug for ApiTls {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ApiTls")
            .field("cert", &self.cert)
            .field("key", &self.key)
            .finish_non_exhaustive()
    }
}

impl ApiTls {
    /// Reads the certificate chain (PEM, the server's certificate first) and its
    /// private key (PEM: PKCS #8, PKCS #1 or SEC 1) and checks that they belong together.
    pub fn load(cert: &Path, key: &Path) -> Result<ApiTls, TlsError> {
        let acceptor = acceptor(cert, key)?;
        Ok(ApiTls {
            cert: cert.to_owned(),
            key: key.to_owned(),
            acceptor: Live::new(acceptor),
        })
    }

    /// Reads the files again and puts the new certificate in force for the connections
    /// that start from now on; on an error the certificate in force stays.
    pub fn reload(&self) -> Result<(), TlsError> {
        self.acceptor.replace(acceptor(&self.cert, &self.key)?);
        Ok(())
    }

    /// The acceptor for a connection that starts now.
    pub fn acceptor(&self) -> Arc<TlsAcceptor> {
        self.acceptor.current()
    }
}

fn acceptor(cert: &Path, key: &Path) -> Result<TlsAcceptor, TlsError> {
    let file_error = |path: &Path, message: String| TlsError::File {
        path: path.to_owned(),
        message,
    };
    let chain = CertificateDer::pem_file_iter(cert)
        .map_err(|e| file_error(cert, e.to_string()))?
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| file_error(cert, e.to_string()))?;
    if chain.is_empty() {
        return Err(file_error(
            cert,
            "no PEM certificate (-----BEGIN CERTIFICATE-----) in it".to_owned(),
        ));
    }
    // The key's own error text never holds key material.
    let private_key =
        PrivateKeyDer::from_pem_file(key).map_err(|e| file_error(key, e.to_string()))?;
    // ring, as Zenoh's TLS links here: aws-lc-rs would bring its C build for the
    // post-quantum key exchange that rustls deprecates ring's provider for lacking.
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let mut config = ServerConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .map_err(|e| TlsError::Config(e.to_string()))?
        .with_no_client_auth()
        .with_single_cert(chain, private_key)
        .map_err(|e| TlsError::Config(e.to_string()))?;
    config.alpn_protocols = vec![b"http/1.1".to_vec()];
    Ok(TlsAcceptor::from(Arc::new(config)))
}
