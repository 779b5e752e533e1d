//! The PKI folder: the server's own self-signed application certificate
//! (made on first start) and the trust lists of client certificates.
//!
//! ```text
//! pki/own/cert.der          the server's certificate (DER)
//! pki/private/private.pem   its private key (PEM, owner-readable only)
//! pki/trusted/              client certificates the server accepts
//! pki/rejected/             certificates of clients that tried and were refused
//! ```
//!
//! `private/` is kept for the owner only (mode 0700), so the key is never
//! readable by others, even before its own mode is set. Certificates and
//! the key are read within [`MAX_CERTIFICATE_BYTES`] ([`fileio`]).
//!
//! A certificate is looked up by file name, `CN [SHA1 thumbprint].der`, as
//! the OPC UA stack writes it into `rejected/`; [`trust_client_certificate`]
//! files one under that name.

use std::net::IpAddr;
use std::path::{Path, PathBuf};

use opcua::crypto::{CertificateStore, PrivateKey, X509, X509Data};
use opcua::types::{ApplicationDescription, ApplicationType, LocalizedText, UAString};

use crate::{APPLICATION_NAME, APPLICATION_URI, PRODUCT_URI, UaError};

/// Validity of the server certificate made on first start (days). Delete
/// both `own/cert.der` and `private/private.pem` to make a new one.
pub const CERTIFICATE_DAYS: u32 = 5 * 365;

fn pki_err(path: &Path, what: impl Into<String>) -> UaError {
    UaError::Pki {
        path: path.to_owned(),
        what: what.into(),
    }
}

/// The most bytes a certificate or key file may have: a certificate is 1
/// to 2 KiB, an RSA key in PEM about 3 KiB; 64 KiB fits any of them.
pub const MAX_CERTIFICATE_BYTES: u64 = 64 * 1024;

fn ensure_dir(path: &Path) -> Result<(), UaError> {
    std::fs::create_dir_all(path).map_err(|e| pki_err(path, e.to_string()))
}

/// The bytes of a certificate or key file, within [`MAX_CERTIFICATE_BYTES`].
fn read_limited(path: &Path, kind: &'static str) -> Result<Vec<u8>, UaError> {
    fileio::read_bytes(path, fileio::Limit::new(kind, MAX_CERTIFICATE_BYTES))
        .map_err(|e| pki_err(path, e.problem.to_string()))
}

/// A certificate file, `.der` or `.pem`.
fn read_certificate(path: &Path) -> Result<X509, UaError> {
    let der = match path.extension().and_then(|e| e.to_str()) {
        Some("der") => true,
        Some("pem") => false,
        _ => {
            return Err(pki_err(
                path,
                "only .der and .pem certificates are supported",
            ));
        }
    };
    let bytes = read_limited(path, "certificate")?;
    let cert = if der {
        X509::from_der(&bytes)
    } else {
        X509::from_pem(&bytes)
    };
    cert.map_err(|_| pki_err(path, "not a certificate"))
}

/// The server certificate's path in `pki_dir`.
pub fn own_certificate(pki_dir: &Path) -> PathBuf {
    pki_dir.join("own").join("cert.der")
}

/// The server private key's path in `pki_dir`.
pub fn own_private_key(pki_dir: &Path) -> PathBuf {
    pki_dir.join("private").join("private.pem")
}

/// Makes the PKI folders, and the server's certificate and key when neither
/// exists; checks that both can be read when they do.
pub fn ensure_own_certificate(pki_dir: &Path, host: &str, ip: IpAddr) -> Result<(), UaError> {
    for sub in ["own", "private", "trusted", "rejected"] {
        ensure_dir(&pki_dir.join(sub))?;
    }
    restrict(&pki_dir.join("private"), 0o700)?;
    let cert = own_certificate(pki_dir);
    let key = own_private_key(pki_dir);
    match (cert.exists(), key.exists()) {
        (true, true) => {
            read_certificate(&cert)?;
            PrivateKey::from_pem(&read_limited(&key, "private key")?)
                .map_err(|_| pki_err(&key, "not a PEM private key"))?;
            Ok(())
        }
        (false, false) => {
            let description = ApplicationDescription {
                application_uri: UAString::from(APPLICATION_URI),
                product_uri: UAString::from(PRODUCT_URI),
                application_name: LocalizedText::new("", APPLICATION_NAME),
                application_type: ApplicationType::Server,
                gateway_server_uri: UAString::null(),
                discovery_profile_uri: UAString::null(),
                discovery_urls: None,
            };
            let mut addresses = vec![
                host.trim_start_matches('[')
                    .trim_end_matches(']')
                    .to_string(),
            ];
            if !ip.is_unspecified() {
                addresses.push(ip.to_string());
            }
            addresses.dedup();
            let mut data = X509Data::from((description, Some(addresses)));
            data.certificate_duration_days = CERTIFICATE_DAYS;
            CertificateStore::create_certificate_and_key(&data, false, &cert, &key)
                .map_err(|e| pki_err(&cert, e))?;
            restrict(&key, 0o600)
        }
        (true, false) => Err(pki_err(
            &key,
            "missing while the certificate exists: restore it, or delete the certificate to make a new pair",
        )),
        (false, true) => Err(pki_err(
            &cert,
            "missing while the private key exists: restore it, or delete the key to make a new pair",
        )),
    }
}

/// Sets the mode of `path` (the key 0600, its folder 0700).
#[cfg(unix)]
fn restrict(path: &Path, mode: u32) -> Result<(), UaError> {
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode))
        .map_err(|e| pki_err(path, e.to_string()))
}

#[cfg(not(unix))]
fn restrict(_path: &Path, _mode: u32) -> Result<(), UaError> {
    Ok(())
}

/// Trusts a client's certificate (`.der` or `.pem`): files it in
/// `pki_dir/trusted` under the name the server looks for and removes it from
/// `pki_dir/rejected`. Returns the trusted file's path. Takes effect for the
/// next connection, without a restart.
pub fn trust_client_certificate(pki_dir: &Path, certificate: &Path) -> Result<PathBuf, UaError> {
    let cert = read_certificate(certificate)?;
    let der = cert
        .to_der()
        .map_err(|e| pki_err(certificate, e.to_string()))?;
    let name = CertificateStore::cert_file_name(&cert);
    let trusted_dir = pki_dir.join("trusted");
    ensure_dir(&trusted_dir)?;
    let trusted = trusted_dir.join(&name);
    std::fs::write(&trusted, der).map_err(|e| pki_err(&trusted, e.to_string()))?;
    let rejected = pki_dir.join("rejected").join(&name);
    if rejected.exists() {
        std::fs::remove_file(&rejected).map_err(|e| pki_err(&rejected, e.to_string()))?;
    }
    Ok(trusted)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn the_certificate_is_made_once_and_kept() {
        let dir = tempfile::tempdir().unwrap();
        let pki = dir.path().join("pki");
        ensure_own_certificate(&pki, "127.0.0.1", "127.0.0.1".parse().unwrap()).unwrap();
        let first = std::fs::read(own_certificate(&pki)).unwrap();
        ensure_own_certificate(&pki, "127.0.0.1", "127.0.0.1".parse().unwrap()).unwrap();
        assert_eq!(std::fs::read(own_certificate(&pki)).unwrap(), first);
        assert!(pki.join("trusted").is_dir() && pki.join("rejected").is_dir());
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(own_private_key(&pki))
                .unwrap()
                .permissions()
                .mode();
            assert_eq!(mode & 0o077, 0, "the key is for the owner only: {mode:o}");
            let mode = std::fs::metadata(pki.join("private"))
                .unwrap()
                .permissions()
                .mode();
            assert_eq!(mode & 0o777, 0o700, "its folder too: {mode:o}");
        }

        // A client certificate (the server's own will do) is trusted by
        // name and taken out of rejected/.
        let name = CertificateStore::cert_file_name(
            &CertificateStore::read_cert(&own_certificate(&pki)).unwrap(),
        );
        std::fs::write(pki.join("rejected").join(&name), &first).unwrap();
        let trusted = trust_client_certificate(&pki, &own_certificate(&pki)).unwrap();
        assert_eq!(trusted, pki.join("trusted").join(&name));
        assert_eq!(std::fs::read(&trusted).unwrap(), first);
        assert!(!pki.join("rejected").join(&name).exists());

        // Half a pair is an error, not a silent new identity.
        std::fs::remove_file(own_private_key(&pki)).unwrap();
        let e =
            ensure_own_certificate(&pki, "127.0.0.1", "127.0.0.1".parse().unwrap()).unwrap_err();
        assert!(e.to_string().contains("private.pem"), "{e}");
    }

    #[test]
    fn bad_certificate_files_are_clear_errors() {
        let dir = tempfile::tempdir().unwrap();
        let junk = dir.path().join("client.der");
        std::fs::write(&junk, b"not a certificate").unwrap();
        let e = trust_client_certificate(dir.path(), &junk)
            .unwrap_err()
            .to_string();
        assert!(e.contains("client.der"), "{e}");
        let missing =
            trust_client_certificate(dir.path(), &dir.path().join("none.der")).unwrap_err();
        assert!(missing.to_string().contains("none.der"), "{missing}");
        // A file without end is refused at the limit.
        #[cfg(unix)]
        {
            let endless = dir.path().join("endless.der");
            std::os::unix::fs::symlink("/dev/zero", &endless).unwrap();
            let e = trust_client_certificate(dir.path(), &endless)
                .unwrap_err()
                .to_string();
            assert!(
                e.contains(&format!("larger than {MAX_CERTIFICATE_BYTES} bytes")),
                "{e}"
            );
        }
    }
}
