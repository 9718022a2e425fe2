//! TLS to the database, set as libpq sets it: `sslmode` and `sslrootcert` in the `--store`
//! URL (`postgres://USER:PASSWORD@HOST:PORT/DATABASE?sslmode=verify-full&sslrootcert=FILE`),
//! through rustls (tokio-postgres-rustls; the `ring` provider).
//!
//! | `sslmode` | TLS | the server's certificate |
//! |---|---|---|
//! | `disable` | never | - |
//! | `prefer` (the default) | when the server offers it, else plain | not checked |
//! | `require` | always (no TLS: the connection fails) | not checked; checked as `verify-ca` when `sslrootcert` is given |
//! | `verify-ca` | always | signed by a CA of `sslrootcert` |
//! | `verify-full` | always | signed by a CA of `sslrootcert` and naming the host connected to |
//!
//! `sslrootcert` is a PEM file of one or more CA certificates (a managed database's CA
//! bundle); without it `verify-ca` and `verify-full` read `~/.postgresql/root.crt`, as libpq
//! does, and refuse to start without one. An unchecked certificate still gives an encrypted
//! connection, not an authenticated one: against anyone who can intercept the connection use
//! `verify-full`. tokio-postgres itself reads `sslmode` only up to `require` and no
//! `sslrootcert`, so both are taken out of the URL here.

use super::{Result, StoreError};
use rustls::client::danger::{HandshakeSignatureValid, ServerCertVerified, ServerCertVerifier};
use rustls::client::WebPkiServerVerifier;
use rustls::crypto::CryptoProvider;
use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, ServerName, UnixTime};
use rustls::{
    CertificateError, ClientConfig, DigitallySignedStruct, RootCertStore, SignatureScheme,
};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use tokio_postgres_rustls::MakeRustlsConnect;

/// libpq's `sslmode` values this store takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SslMode {
    /// Plain connections only.
    Disable,
    /// TLS when the server offers it; its certificate is not checked.
    Prefer,
    /// TLS always; the certificate is not checked.
    Require,
    /// TLS always; the certificate chains to a trusted CA.
    VerifyCa,
    /// TLS always; the certificate chains to a trusted CA and names the host.
    VerifyFull,
}

impl SslMode {
    fn parse(value: &str) -> Result<Self> {
        Ok(match value {
            "disable" => SslMode::Disable,
            "prefer" => SslMode::Prefer,
            "require" => SslMode::Require,
            "verify-ca" => SslMode::VerifyCa,
            "verify-full" => SslMode::VerifyFull,
            other => {
                return Err(StoreError::Config(format!(
                    "sslmode={other:?}: use disable, prefer, require, verify-ca or verify-full"
                )))
            }
        })
    }

    /// What tokio-postgres is told: whether TLS is tried, and whether it is needed.
    pub fn driver_mode(self) -> tokio_postgres::config::SslMode {
        use tokio_postgres::config::SslMode as Driver;
        match self {
            SslMode::Disable => Driver::Disable,
            SslMode::Prefer => Driver::Prefer,
            SslMode::Require | SslMode::VerifyCa | SslMode::VerifyFull => Driver::Require,
        }
    }
}

/// The TLS of a store: the mode and the connector every connection uses.
#[derive(Clone)]
pub struct Tls {
    /// The mode (after `require` with a CA file became `verify-ca`).
    pub mode: SslMode,
    /// The connector of the pool's and the listener's connections.
    pub connector: MakeRustlsConnect,
}

impl std::fmt::Debug for Tls {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Tls").field("mode", &self.mode).finish()
    }
}

/// Takes `sslmode` and `sslrootcert` out of the URL's query; returns the URL for
/// tokio-postgres and the TLS they ask for.
pub fn configure(url: &str) -> Result<(String, Tls)> {
    let (base, query) = url.split_once('?').unwrap_or((url, ""));
    let (mut mode, mut root) = (SslMode::Prefer, None::<PathBuf>);
    let mut kept = vec![];
    for pair in query.split('&').filter(|p| !p.is_empty()) {
        let (key, value) = pair.split_once('=').unwrap_or((pair, ""));
        match key {
            "sslmode" => mode = SslMode::parse(&percent_decoded(value)?)?,
            "sslrootcert" => root = Some(PathBuf::from(percent_decoded(value)?)),
            _ => kept.push(pair),
        }
    }
    if mode == SslMode::Require && root.is_some() {
        // libpq: a CA file makes `require` check the chain
        mode = SslMode::VerifyCa;
    }
    // ring, not aws-lc-rs (whose post-quantum key exchange is why rustls 0.23.48 marks
    // ring's provider deprecated): aws-lc-rs needs a C build of aws-lc with cmake, which the
    // machines this builds on lack; ring's key exchange (X25519, P-256) every PostgreSQL
    // server negotiates
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let verifier: Arc<dyn ServerCertVerifier> = match mode {
        SslMode::Disable | SslMode::Prefer | SslMode::Require => {
            Arc::new(Unchecked(provider.clone()))
        }
        SslMode::VerifyCa | SslMode::VerifyFull => {
            let roots = roots(root.as_deref())?;
            let webpki = WebPkiServerVerifier::builder_with_provider(roots, provider.clone())
                .build()
                .map_err(|e| StoreError::Config(format!("sslrootcert: {e}")))?;
            match mode {
                SslMode::VerifyFull => webpki,
                _ => Arc::new(ChainOnly(webpki)),
            }
        }
    };
    let config = ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .map_err(|e| StoreError::Config(format!("TLS: {e}")))?
        .dangerous()
        .with_custom_certificate_verifier(verifier)
        .with_no_client_auth();
    let url = match kept.is_empty() {
        true => base.to_string(),
        false => format!("{base}?{}", kept.join("&")),
    };
    let connector = MakeRustlsConnect::new(config);
    Ok((url, Tls { mode, connector }))
}

/// A URL query value with its `%XX` escapes decoded.
fn percent_decoded(value: &str) -> Result<String> {
    let bytes = value.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i] == b'%' {
            let hex = value
                .get(i + 1..i + 3)
                .and_then(|h| u8::from_str_radix(h, 16).ok())
                .ok_or_else(|| StoreError::Config(format!("a bad %-escape in {value:?}")))?;
            out.push(hex);
            i += 3;
        } else {
            out.push(bytes[i]);
            i += 1;
        }
    }
    String::from_utf8(out).map_err(|_| StoreError::Config(format!("{value:?} is not UTF-8")))
}

/// The CA certificates of `file` (PEM), or of libpq's default `~/.postgresql/root.crt`.
fn roots(file: Option<&Path>) -> Result<Arc<RootCertStore>> {
    let default = std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".postgresql/root.crt"));
    let path = match (file, &default) {
        (Some(f), _) => f.to_path_buf(),
        (None, Some(d)) if d.exists() => d.clone(),
        _ => {
            return Err(StoreError::Config(
                "sslmode verify-ca and verify-full need the CA certificates: add \
                 sslrootcert=FILE (PEM) to the URL, or put them in ~/.postgresql/root.crt"
                    .into(),
            ))
        }
    };
    let unreadable = |e: &dyn std::fmt::Display| {
        StoreError::Config(format!("sslrootcert {}: {e}", path.display()))
    };
    let mut store = RootCertStore::empty();
    for cert in CertificateDer::pem_file_iter(&path).map_err(|e| unreadable(&e))? {
        let cert = cert.map_err(|e| unreadable(&e))?;
        store.add(cert).map_err(|e| unreadable(&e))?;
    }
    if store.is_empty() {
        return Err(unreadable(&"no certificate in the file"));
    }
    Ok(Arc::new(store))
}

/// `prefer` and `require`: any certificate; the handshake's signatures are still checked (so
/// the connection is encrypted with the key of the certificate shown).
#[derive(Debug)]
struct Unchecked(Arc<CryptoProvider>);

impl ServerCertVerifier for Unchecked {
    fn verify_server_cert(
        &self,
        _end_entity: &CertificateDer<'_>,
        _intermediates: &[CertificateDer<'_>],
        _server_name: &ServerName<'_>,
        _ocsp_response: &[u8],
        _now: UnixTime,
    ) -> Result<ServerCertVerified, rustls::Error> {
        Ok(ServerCertVerified::assertion())
    }

    fn verify_tls12_signature(
        &self,
        message: &[u8],
        cert: &CertificateDer<'_>,
        dss: &DigitallySignedStruct,
    ) -> Result<HandshakeSignatureValid, rustls::Error> {
        let algorithms = &self.0.signature_verification_algorithms;
        rustls::crypto::verify_tls12_signature(message, cert, dss, algorithms)
    }

    fn verify_tls13_signature(
        &self,
        message: &[u8],
        cert: &CertificateDer<'_>,
        dss: &DigitallySignedStruct,
    ) -> Result<HandshakeSignatureValid, rustls::Error> {
        let algorithms = &self.0.signature_verification_algorithms;
        rustls::crypto::verify_tls13_signature(message, cert, dss, algorithms)
    }

    fn supported_verify_schemes(&self) -> Vec<SignatureScheme> {
        self.0.signature_verification_algorithms.supported_schemes()
    }
}

/// `verify-ca`: the chain is checked, the name is not (webpki checks the chain first, so a
/// name error means the chain held).
#[derive(Debug)]
struct ChainOnly(Arc<WebPkiServerVerifier>);

impl ServerCertVerifier for ChainOnly {
    fn verify_server_cert(
        &self,
        end_entity: &CertificateDer<'_>,
        intermediates: &[CertificateDer<'_>],
        server_name: &ServerName<'_>,
        ocsp_response: &[u8],
        now: UnixTime,
    ) -> Result<ServerCertVerified, rustls::Error> {
        match self
            .0
            .verify_server_cert(end_entity, intermediates, server_name, ocsp_response, now)
        {
            Err(rustls::Error::InvalidCertificate(
                CertificateError::NotValidForName | CertificateError::NotValidForNameContext { .. },
            )) => Ok(ServerCertVerified::assertion()),
            other => other,
        }
    }

    fn verify_tls12_signature(
        &self,
        message: &[u8],
        cert: &CertificateDer<'_>,
        dss: &DigitallySignedStruct,
    ) -> Result<HandshakeSignatureValid, rustls::Error> {
        self.0.verify_tls12_signature(message, cert, dss)
    }

    fn verify_tls13_signature(
        &self,
        message: &[u8],
        cert: &CertificateDer<'_>,
        dss: &DigitallySignedStruct,
    ) -> Result<HandshakeSignatureValid, rustls::Error> {
        self.0.verify_tls13_signature(message, cert, dss)
    }

    fn supported_verify_schemes(&self) -> Vec<SignatureScheme> {
        self.0.supported_verify_schemes()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_url_keeps_what_tokio_postgres_reads() {
        let (url, tls) =
            configure("postgres://u:p@h:5/db?sslmode=require&application_name=x").expect("require");
        assert_eq!(url, "postgres://u:p@h:5/db?application_name=x");
        assert_eq!(tls.mode, SslMode::Require);
        let (url, tls) = configure("postgres://u@h/db").expect("default");
        assert_eq!(
            (url.as_str(), tls.mode),
            ("postgres://u@h/db", SslMode::Prefer)
        );
        let (_, tls) = configure("postgres://u@h/db?sslmode=disable").expect("disable");
        assert_eq!(tls.mode, SslMode::Disable);
        for bad in [
            "sslmode=allow",
            "sslmode=verify",
            "sslmode=require&sslrootcert=/nope/ca.pem",
        ] {
            let e = configure(&format!("postgres://u@h/db?{bad}")).unwrap_err();
            assert!(matches!(e, StoreError::Config(_)), "{bad}: {e}");
        }
        assert_eq!(percent_decoded("%2Ftmp%2Fca.pem").unwrap(), "/tmp/ca.pem");
        assert!(percent_decoded("%zz").is_err());
    }
}
