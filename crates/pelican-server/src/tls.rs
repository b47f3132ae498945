//! TLS and mutual TLS for the gRPC port (rustls with the ring provider, through tonic).
//!
//! The PEM files are read and parsed here, before any model is loaded, so a typo in a path or a
//! key pasted into the certificate file fails at start-up with the file's name instead of as an
//! anonymous handshake error on the first call. With a client CA the server requires every
//! client to present a certificate signed by it (mutual TLS); without one any client that
//! trusts the server's chain may connect, and bearer tokens ([`crate::auth`]) can still gate
//! the calls.

use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use rustls_pki_types::pem::PemObject;
use rustls_pki_types::{CertificateDer, PrivateKeyDer};
use tonic::transport::{Certificate, Identity, ServerTlsConfig};

/// How long a client may take to finish the TLS handshake. Without a bound, connections that
/// never finish it would each hold a socket and a task forever.
pub const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(10);

/// Paths of the PEM files of a TLS setup (what `pelican serve --tls-*` names).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TlsFiles {
    /// The server's certificate chain, leaf first.
    pub cert_chain: PathBuf,
    /// The private key of the leaf certificate (PKCS#8, PKCS#1 or SEC1).
    pub key: PathBuf,
    /// CA certificates that sign client certificates; set = clients must present one.
    pub client_ca: Option<PathBuf>,
}

/// A PEM document with the name it is reported under.
#[derive(Clone)]
struct Pem {
    source: String,
    bytes: Vec<u8>,
}

/// A checked TLS setup: the chain and the CA parse, the key parses and matches the leaf.
/// Its `Debug` shows only where the PEMs came from, never the key.
#[derive(Clone)]
pub struct TlsConfig {
    cert_chain: Pem,
    key: Pem,
    client_ca: Option<Pem>,
}

impl fmt::Debug for TlsConfig {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("TlsConfig")
            .field("cert_chain", &self.cert_chain.source)
            .field("key", &self.key.source)
            .field("client_ca", &self.client_ca.as_ref().map(|c| &c.source))
            .finish()
    }
}

/// A TLS setup that cannot be used, naming the file at fault.
#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    #[error("cannot read the TLS {what} `{source_name}`: {error}")]
    Read {
        what: &'static str,
        source_name: String,
        error: std::io::Error,
    },
    #[error("the TLS {what} `{source_name}` is not usable: {reason}")]
    Invalid {
        what: &'static str,
        source_name: String,
        reason: String,
    },
    #[error(
        "TLS with certificate chain `{cert_chain}` and key `{key}`{ca} cannot be set up: {reason}",
        ca = client_ca.as_ref().map(|c| format!(" and client CA `{c}`")).unwrap_or_default()
    )]
    Setup {
        cert_chain: String,
        key: String,
        client_ca: Option<String>,
        reason: String,
    },
}

const CHAIN: &str = "certificate chain";
const KEY: &str = "private key";
const CLIENT_CA: &str = "client CA";

fn read(what: &'static str, path: &Path) -> Result<Pem, TlsError> {
    let source = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|error| TlsError::Read {
        what,
        source_name: source.clone(),
        error,
    })?;
    Ok(Pem { source, bytes })
}

/// Every certificate of a PEM file; at least one, and nothing unparsable.
fn certificates(what: &'static str, pem: &Pem) -> Result<usize, TlsError> {
    let invalid = |reason: String| TlsError::Invalid {
        what,
        source_name: pem.source.clone(),
        reason,
    };
    let mut count = 0;
    for item in CertificateDer::pem_slice_iter(&pem.bytes) {
        item.map_err(|e| invalid(format!("bad PEM certificate: {e}")))?;
        count += 1;
    }
    if count == 0 {
        return Err(invalid(
            "holds no `-----BEGIN CERTIFICATE-----` section".into(),
        ));
    }
    Ok(count)
}

fn private_key(pem: &Pem) -> Result<(), TlsError> {
    PrivateKeyDer::from_pem_slice(&pem.bytes)
        .map(|_| ())
        .map_err(|e| TlsError::Invalid {
            what: KEY,
            source_name: pem.source.clone(),
            reason: format!(
                "needs one PEM private key (PKCS#8 `PRIVATE KEY`, `RSA PRIVATE KEY` or \
                 `EC PRIVATE KEY`): {e}"
            ),
        })
}

impl TlsConfig {
    /// Reads and checks the files of `files`.
    pub fn load(files: &TlsFiles) -> Result<Self, TlsError> {
        let cert_chain = read(CHAIN, &files.cert_chain)?;
        let key = read(KEY, &files.key)?;
        let client_ca = files
            .client_ca
            .as_deref()
            .map(|p| read(CLIENT_CA, p))
            .transpose()?;
        Self::checked(cert_chain, key, client_ca)
    }

    /// A setup from PEM text held in memory (tests, secrets managers); errors name the
    /// documents `<certificate chain>`, `<private key>` and `<client CA>`.
    pub fn from_pem(
        cert_chain: impl Into<Vec<u8>>,
        key: impl Into<Vec<u8>>,
        client_ca: Option<Vec<u8>>,
    ) -> Result<Self, TlsError> {
        let memory = |what: &str, bytes: Vec<u8>| Pem {
            source: format!("<{what}>"),
            bytes,
        };
        Self::checked(
            memory(CHAIN, cert_chain.into()),
            memory(KEY, key.into()),
            client_ca.map(|b| memory(CLIENT_CA, b)),
        )
    }

    fn checked(cert_chain: Pem, key: Pem, client_ca: Option<Pem>) -> Result<Self, TlsError> {
        certificates(CHAIN, &cert_chain)?;
        private_key(&key)?;
        if let Some(ca) = &client_ca {
            certificates(CLIENT_CA, ca)?;
        }
        let config = Self {
            cert_chain,
            key,
            client_ca,
        };
        // Building the acceptor is what checks that the key belongs to the leaf certificate
        // and that the CA certificates are usable trust anchors; do it now, not on the first
        // connection.
        tonic::transport::Server::builder()
            .tls_config(config.server_tls_config())
            .map_err(|e| config.setup_error(&e))?;
        Ok(config)
    }

    /// True when clients must present a certificate signed by the client CA.
    pub fn requires_client_certs(&self) -> bool {
        self.client_ca.is_some()
    }

    /// tonic's server settings for this setup.
    pub fn server_tls_config(&self) -> ServerTlsConfig {
        let mut tls = ServerTlsConfig::new()
            .identity(Identity::from_pem(&self.cert_chain.bytes, &self.key.bytes))
            .timeout(HANDSHAKE_TIMEOUT);
        if let Some(ca) = &self.client_ca {
            // client_auth_optional stays false: a client without a certificate is refused in
            // the handshake.
            tls = tls.client_ca_root(Certificate::from_pem(&ca.bytes));
        }
        tls
    }

    /// A failure of tonic / rustls to use this setup, naming its files.
    pub(crate) fn setup_error(&self, error: &dyn std::error::Error) -> TlsError {
        let mut reason = error.to_string();
        let mut source = error.source();
        while let Some(s) = source {
            reason.push_str(": ");
            reason.push_str(&s.to_string());
            source = s.source();
        }
        TlsError::Setup {
            cert_chain: self.cert_chain.source.clone(),
            key: self.key.source.clone(),
            client_ca: self.client_ca.as_ref().map(|c| c.source.clone()),
            reason,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Keys {
        cert: String,
        key: String,
        other_key: String,
    }

    fn keys() -> Keys {
        let key = rcgen::KeyPair::generate().unwrap();
        let cert = rcgen::CertificateParams::new(vec!["localhost".into()])
            .unwrap()
            .self_signed(&key)
            .unwrap();
        Keys {
            cert: cert.pem(),
            key: key.serialize_pem(),
            other_key: rcgen::KeyPair::generate().unwrap().serialize_pem(),
        }
    }

    #[test]
    fn files_are_named_in_errors() {
        let dir = tempfile::tempdir().unwrap();
        let k = keys();
        let cert = dir.path().join("server.pem");
        let key = dir.path().join("server.key");
        std::fs::write(&cert, &k.cert).unwrap();
        std::fs::write(&key, &k.key).unwrap();
        let files = |cert: &Path, key: &Path, ca: Option<&Path>| TlsFiles {
            cert_chain: cert.to_path_buf(),
            key: key.to_path_buf(),
            client_ca: ca.map(Path::to_path_buf),
        };
        let ok = TlsConfig::load(&files(&cert, &key, None)).unwrap();
        assert!(!ok.requires_client_certs());
        let debug = format!("{ok:?}");
        assert!(!debug.contains("PRIVATE"), "{debug}");

        let missing = dir.path().join("missing.pem");
        let err = TlsConfig::load(&files(&missing, &key, None)).unwrap_err();
        assert!(matches!(err, TlsError::Read { .. }), "{err}");
        assert!(err.to_string().contains("missing.pem"), "{err}");
        assert!(err.to_string().contains("certificate chain"), "{err}");

        // Key and certificate swapped.
        let err = TlsConfig::load(&files(&key, &cert, None)).unwrap_err();
        assert!(err.to_string().contains("server.key"), "{err}");
        assert!(err.to_string().contains("BEGIN CERTIFICATE"), "{err}");

        let garbage = dir.path().join("garbage.pem");
        std::fs::write(&garbage, "not a pem file").unwrap();
        let err = TlsConfig::load(&files(&cert, &garbage, None)).unwrap_err();
        assert!(err.to_string().contains("garbage.pem"), "{err}");
        assert!(err.to_string().contains("private key"), "{err}");
        let err = TlsConfig::load(&files(&cert, &key, Some(&garbage))).unwrap_err();
        assert!(err.to_string().contains("client CA `"), "{err}");

        let truncated = dir.path().join("truncated.pem");
        std::fs::write(&truncated, &k.cert[..k.cert.len() / 2]).unwrap();
        let err = TlsConfig::load(&files(&truncated, &key, None)).unwrap_err();
        assert!(err.to_string().contains("truncated.pem"), "{err}");
    }

    #[test]
    fn a_key_of_another_certificate_is_refused() {
        let k = keys();
        let err = TlsConfig::from_pem(k.cert.clone(), k.other_key.clone(), None).unwrap_err();
        assert!(matches!(err, TlsError::Setup { .. }), "{err}");
        assert!(err.to_string().contains("<private key>"), "{err}");
        let ok = TlsConfig::from_pem(k.cert.clone(), k.key, Some(k.cert.into_bytes())).unwrap();
        assert!(ok.requires_client_certs());
    }
}
