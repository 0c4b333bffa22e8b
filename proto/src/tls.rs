//! TLS for the gRPC connections (rustls through tonic): the PEM files a coordinator serves with (certificate
//! chain and private key) and the CA certificate clients and workers trust, checked here so that a missing or
//! garbage file is named with what was expected instead of failing later inside the handshake; and the client
//! endpoint for a coordinator URL, where `https://` needs a CA file and `http://` refuses one.

use rustls_pki_types::pem::{self, PemObject};
use rustls_pki_types::{CertificateDer, PrivateKeyDer};
use std::path::{Path, PathBuf};
use tonic::transport::{Certificate, ClientTlsConfig, Endpoint, Identity, ServerTlsConfig};

/// Environment variable naming the CA certificate (PEM) that clients and workers trust.
pub const TLS_CA_ENV: &str = "MDD_TLS_CA";

const CERT_EXPECTED: &str = "a PEM file with at least one -----BEGIN CERTIFICATE----- block";
const KEY_EXPECTED: &str =
    "a PEM file with a -----BEGIN PRIVATE KEY----- (PKCS#8), RSA PRIVATE KEY or EC PRIVATE KEY block";

#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    #[error("{what} {path}: cannot read it: {source}")]
    Read {
        what: &'static str,
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{what} {path}: {problem}; expected {expected}")]
    NotPem {
        what: &'static str,
        path: PathBuf,
        problem: String,
        expected: &'static str,
    },
    #[error("'{url}' is not a valid coordinator URL (e.g. http://127.0.0.1:50051, or https://HOST:50051 with TLS): {source}")]
    BadUrl {
        url: String,
        source: tonic::transport::Error,
    },
    #[error("the coordinator URL {url} is https:// but no CA certificate is given: pass --tls-ca FILE (or set {TLS_CA_ENV}) naming the PEM certificate of the CA that signed the coordinator's certificate (for a self-signed one, that certificate itself)")]
    NoCa { url: String },
    #[error("a CA certificate is given ({ca}) but the coordinator URL {url} is plain http://: use an https:// URL to connect over TLS, or drop --tls-ca / {TLS_CA_ENV}")]
    CaWithoutHttps { url: String, ca: PathBuf },
    #[error("TLS settings for {url}: {source}")]
    Config {
        url: String,
        source: tonic::transport::Error,
    },
}

fn read(path: &Path, what: &'static str) -> Result<Vec<u8>, TlsError> {
    std::fs::read(path).map_err(|source| TlsError::Read {
        what,
        path: path.to_path_buf(),
        source,
    })
}

fn not_pem(path: &Path, what: &'static str, problem: String, expected: &'static str) -> TlsError {
    TlsError::NotPem {
        what,
        path: path.to_path_buf(),
        problem,
        expected,
    }
}

/// The PEM text of a file holding one or more certificates (`what` names the file's role in messages), after
/// checking that every CERTIFICATE block decodes and that there is at least one.
pub fn read_certificates(path: &Path, what: &'static str) -> Result<Vec<u8>, TlsError> {
    let text = read(path, what)?;
    let mut count = 0usize;
    for cert in CertificateDer::pem_slice_iter(&text) {
        cert.map_err(|e| not_pem(path, what, format!("unreadable PEM ({e})"), CERT_EXPECTED))?;
        count += 1;
    }
    if count == 0 {
        return Err(not_pem(
            path,
            what,
            "no certificate in it".into(),
            CERT_EXPECTED,
        ));
    }
    Ok(text)
}

/// The PEM text of a file holding a private key, after checking that it holds one that decodes.
pub fn read_private_key(path: &Path, what: &'static str) -> Result<Vec<u8>, TlsError> {
    let text = read(path, what)?;
    match PrivateKeyDer::from_pem_slice(&text) {
        Ok(_) => Ok(text),
        Err(pem::Error::NoItemsFound) => Err(not_pem(
            path,
            what,
            "no private key in it".into(),
            KEY_EXPECTED,
        )),
        Err(e) => Err(not_pem(
            path,
            what,
            format!("unreadable PEM ({e})"),
            KEY_EXPECTED,
        )),
    }
}

/// The server side: the certificate chain and private key the coordinator presents.
pub fn server_config(cert: &Path, key: &Path) -> Result<ServerTlsConfig, TlsError> {
    let cert = read_certificates(cert, "TLS certificate (--tls-cert)")?;
    let key = read_private_key(key, "TLS private key (--tls-key)")?;
    Ok(ServerTlsConfig::new().identity(Identity::from_pem(cert, key)))
}

/// The CA file named by [`TLS_CA_ENV`], if set and not empty.
pub fn ca_from_env() -> Option<PathBuf> {
    std::env::var_os(TLS_CA_ENV)
        .filter(|s| !s.is_empty())
        .map(PathBuf::from)
}

/// The gRPC endpoint of a coordinator URL: over TLS trusting the certificates in `ca` for `https://`, plain
/// for `http://`. A mismatch (https without a CA, a CA with http) is refused with what to change.
pub fn endpoint(url: &str, ca: Option<&Path>) -> Result<Endpoint, TlsError> {
    let endpoint = Endpoint::from_shared(url.to_string()).map_err(|source| TlsError::BadUrl {
        url: url.to_string(),
        source,
    })?;
    let https = endpoint.uri().scheme_str() == Some("https");
    match (https, ca) {
        (false, None) => Ok(endpoint),
        (false, Some(ca)) => Err(TlsError::CaWithoutHttps {
            url: url.to_string(),
            ca: ca.to_path_buf(),
        }),
        (true, None) => Err(TlsError::NoCa {
            url: url.to_string(),
        }),
        (true, Some(ca)) => {
            let pem = read_certificates(ca, "CA certificate (--tls-ca)")?;
            let tls = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(pem));
            endpoint.tls_config(tls).map_err(|source| TlsError::Config {
                url: url.to_string(),
                source,
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // A real self-signed certificate and key are made by the end-to-end tests (tests/tests/tls.rs); here only the
    // shape of the PEM matters, so a short well-formed block is enough.
    const CERT: &str = "-----BEGIN CERTIFICATE-----\nMIIBAA==\n-----END CERTIFICATE-----\n";
    const KEY: &str = "-----BEGIN PRIVATE KEY-----\nMIIBAA==\n-----END PRIVATE KEY-----\n";

    fn file(dir: &Path, name: &str, text: &str) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn pem_files_are_checked_and_named_with_what_was_expected() {
        let dir = tempfile::tempdir().unwrap();
        let cert = file(dir.path(), "cert.pem", CERT);
        let key = file(dir.path(), "key.pem", KEY);
        assert_eq!(read_certificates(&cert, "c").unwrap(), CERT.as_bytes());
        assert_eq!(read_private_key(&key, "k").unwrap(), KEY.as_bytes());

        // Missing: the path is named.
        let missing = dir.path().join("nope.pem");
        let e = read_certificates(&missing, "CA certificate").unwrap_err();
        assert!(matches!(e, TlsError::Read { .. }), "{e}");
        assert!(e.to_string().contains("nope.pem"), "{e}");

        // Garbage, a key where a certificate belongs, a certificate where the key belongs, broken base64.
        let garbage = file(dir.path(), "garbage.pem", "this is not PEM\n");
        for (path, is_cert) in [
            (&garbage, true),
            (&key, true),
            (&garbage, false),
            (&cert, false),
        ] {
            let e = if is_cert {
                read_certificates(path, "TLS certificate").unwrap_err()
            } else {
                read_private_key(path, "TLS private key").unwrap_err()
            };
            let msg = e.to_string();
            assert!(matches!(e, TlsError::NotPem { .. }), "{msg}");
            assert!(msg.contains(&path.display().to_string()), "{msg}");
            assert!(
                msg.contains(if is_cert {
                    "BEGIN CERTIFICATE"
                } else {
                    "PRIVATE KEY"
                }),
                "{msg}"
            );
        }
        let broken = file(
            dir.path(),
            "broken.pem",
            "-----BEGIN CERTIFICATE-----\n!!!!\n-----END CERTIFICATE-----\n",
        );
        let e = read_certificates(&broken, "c").unwrap_err().to_string();
        assert!(
            e.contains("unreadable PEM") && e.contains("broken.pem"),
            "{e}"
        );
        let e = server_config(&cert, &garbage).unwrap_err().to_string();
        assert!(e.contains("--tls-key") && e.contains("garbage.pem"), "{e}");
    }

    #[test]
    fn the_url_scheme_and_the_ca_must_agree() {
        let dir = tempfile::tempdir().unwrap();
        let ca = file(dir.path(), "ca.pem", CERT);
        assert!(endpoint("http://127.0.0.1:50051", None).is_ok());

        let e = endpoint("https://127.0.0.1:50051", None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("--tls-ca") && e.contains(TLS_CA_ENV), "{e}");

        let e = endpoint("http://127.0.0.1:50051", Some(&ca))
            .unwrap_err()
            .to_string();
        assert!(e.contains("https://") && e.contains("ca.pem"), "{e}");

        let e = endpoint(
            "https://127.0.0.1:50051",
            Some(&dir.path().join("none.pem")),
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("none.pem") && e.contains("CA certificate"),
            "{e}"
        );

        let e = endpoint("not a url", None).unwrap_err();
        assert!(matches!(e, TlsError::BadUrl { .. }), "{e}");
    }
}
