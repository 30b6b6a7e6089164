//! Optional TLS between the parts, off unless configured.
//!
//! - [`ServerTlsArgs`] (in every server's [`crate::ServerArgs`]):
//!   `--tls-cert` + `--tls-key` serve TLS, `--tls-client-ca` also demands
//!   client certificates signed by that CA (mutual TLS).
//! - [`BackendTlsArgs`] (the gateway towards its backends) and
//!   [`GatewayTlsArgs`] (the edge agent and `cordvip health` towards a
//!   server): one shape, `--<whom>-tls-ca` turns TLS on, `--<whom>-tls-domain`
//!   names the certificate's host, `--<whom>-tls-cert` + `--<whom>-tls-key`
//!   present a client certificate; each flag also reads an env var
//!   (`CORDVIP_GATEWAY_BACKEND_TLS_*`, `CORDVIP_EDGE_GATEWAY_TLS_*`). Each
//!   loads into a [`ClientTransport`], which makes every endpoint the
//!   client dials.
//!
//! Files are read and checked when a part starts, so a missing, unreadable
//! or malformed one stops it with the flag named, before any model loads.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use rustls::RootCertStore;
use rustls::pki_types::pem::{self, PemObject};
use rustls::pki_types::{CertificateDer, PrivateKeyDer};
use tonic::transport::{Certificate, ClientTlsConfig, Endpoint, Identity, Server, ServerTlsConfig};

use crate::error_chain;

/// Longest a client may take to finish the TLS handshake; a peer that
/// connects and then says nothing must not hold a connection task forever.
pub const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(10);

/// Why TLS files cannot be used; each names the flag to fix.
#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    #[error("{given} needs {missing} as well")]
    Incomplete {
        given: &'static str,
        missing: &'static str,
    },
    #[error("{flag} {}: cannot read: {source}", path.display())]
    Unreadable {
        flag: &'static str,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{flag} {}: {reason}", path.display())]
    Malformed {
        flag: &'static str,
        path: PathBuf,
        reason: String,
    },
    /// rustls refused the files together (a key that is not the
    /// certificate's, a certificate it cannot parse).
    #[error("{flags}: {reason}")]
    Refused { flags: String, reason: String },
}

/// A server's TLS flags; all absent means plaintext h2c.
#[derive(Debug, Clone, Default, PartialEq, clap::Args)]
pub struct ServerTlsArgs {
    /// Certificate chain (PEM, server certificate first) to serve TLS with;
    /// needs --tls-key. Default: none, plaintext (h2c).
    #[arg(long, value_name = "PEM")]
    pub tls_cert: Option<PathBuf>,
    /// Private key (PEM: PKCS#8, PKCS#1 or SEC1) of --tls-cert.
    #[arg(long, value_name = "PEM")]
    pub tls_key: Option<PathBuf>,
    /// CA certificates (PEM) that client certificates must be signed by:
    /// clients without such a certificate are refused (mutual TLS). Needs
    /// --tls-cert and --tls-key. Default: none, any client may connect.
    #[arg(long, value_name = "PEM")]
    pub tls_client_ca: Option<PathBuf>,
}

impl ServerTlsArgs {
    /// Reads and checks the files: `None` when TLS is off.
    pub fn load(&self) -> Result<Option<ServerTlsConfig>, TlsError> {
        let identity = read_identity(
            ("--tls-cert", self.tls_cert.as_deref()),
            ("--tls-key", self.tls_key.as_deref()),
        )?;
        let Some(identity) = identity else {
            if self.tls_client_ca.is_some() {
                return Err(TlsError::Incomplete {
                    given: "--tls-client-ca",
                    missing: "--tls-cert and --tls-key",
                });
            }
            return Ok(None);
        };
        let mut config = ServerTlsConfig::new()
            .identity(identity)
            .timeout(HANDSHAKE_TIMEOUT);
        if let Some(ca) = &self.tls_client_ca {
            config = config.client_ca_root(read_ca("--tls-client-ca", ca)?);
        }
        // Builds the rustls acceptor now: a key that does not belong to the
        // certificate fails here, at start, not at the first handshake.
        Server::builder()
            .tls_config(config.clone())
            .map_err(|error| TlsError::Refused {
                flags: "--tls-cert, --tls-key, --tls-client-ca".to_owned(),
                reason: error_chain(&error),
            })?;
        Ok(Some(config))
    }
}

/// The flags of one client's TLS: the same shape for every client, under
/// its own prefix (`--backend-tls-…`, `--gateway-tls-…`).
macro_rules! client_tls_args {
    ($(#[$doc:meta])* $name:ident, $prefix:literal, $env:literal, $server:literal) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Default, PartialEq, clap::Args)]
        pub struct $name {
            #[arg(
                id = concat!($prefix, "-tls-ca"),
                long = concat!($prefix, "-tls-ca"),
                env = concat!($env, "_TLS_CA"),
                value_name = "PEM",
                help = concat!(
                    "CA certificates (PEM) to verify ", $server, " with; turns TLS ",
                    "(https) on for that connection. Default: none, plaintext (h2c)"
                )
            )]
            pub ca: Option<PathBuf>,
            #[arg(
                id = concat!($prefix, "-tls-domain"),
                long = concat!($prefix, "-tls-domain"),
                env = concat!($env, "_TLS_DOMAIN"),
                value_name = "NAME",
                help = concat!(
                    "Name that the certificate of ", $server, " must carry. Default: ",
                    "the host of the address dialled. Needs --", $prefix, "-tls-ca"
                )
            )]
            pub domain: Option<String>,
            #[arg(
                id = concat!($prefix, "-tls-cert"),
                long = concat!($prefix, "-tls-cert"),
                env = concat!($env, "_TLS_CERT"),
                value_name = "PEM",
                help = concat!(
                    "Client certificate chain (PEM) to present to ", $server,
                    ", for a server with --tls-client-ca. Needs --", $prefix,
                    "-tls-key and --", $prefix, "-tls-ca. Default: none"
                )
            )]
            pub cert: Option<PathBuf>,
            #[arg(
                id = concat!($prefix, "-tls-key"),
                long = concat!($prefix, "-tls-key"),
                env = concat!($env, "_TLS_KEY"),
                value_name = "PEM",
                help = concat!("Private key (PEM) of --", $prefix, "-tls-cert")
            )]
            pub key: Option<PathBuf>,
        }

        impl $name {
            /// Reads and checks the files: a plaintext transport when no
            /// CA is given.
            pub fn load(&self) -> Result<ClientTransport, TlsError> {
                load_client(
                    ClientFlags {
                        ca: concat!("--", $prefix, "-tls-ca"),
                        domain: concat!("--", $prefix, "-tls-domain"),
                        cert: concat!("--", $prefix, "-tls-cert"),
                        key: concat!("--", $prefix, "-tls-key"),
                    },
                    ClientFiles {
                        ca: self.ca.as_deref(),
                        domain: self.domain.as_deref(),
                        cert: self.cert.as_deref(),
                        key: self.key.as_deref(),
                    },
                )
            }
        }
    };
}

client_tls_args!(
    /// TLS of the gateway's connections to its backends (point-cloud, pose
    /// tracker, encoder, policy): every replica of every backend.
    BackendTlsArgs,
    "backend",
    "CORDVIP_GATEWAY_BACKEND",
    "the backends"
);

client_tls_args!(
    /// TLS of a connection to the gateway (or, for `cordvip health`, to the
    /// server asked).
    GatewayTlsArgs,
    "gateway",
    "CORDVIP_EDGE_GATEWAY",
    "the server"
);

/// The flag names of one client's TLS, for its errors.
struct ClientFlags {
    ca: &'static str,
    domain: &'static str,
    cert: &'static str,
    key: &'static str,
}

struct ClientFiles<'a> {
    ca: Option<&'a Path>,
    domain: Option<&'a str>,
    cert: Option<&'a Path>,
    key: Option<&'a Path>,
}

fn load_client(flags: ClientFlags, files: ClientFiles<'_>) -> Result<ClientTransport, TlsError> {
    let Some(ca) = files.ca else {
        // Without a CA nothing else can apply: refuse rather than ignore.
        let given = [
            (files.domain.is_some(), flags.domain),
            (files.cert.is_some(), flags.cert),
            (files.key.is_some(), flags.key),
        ];
        return match given.into_iter().find(|(is_given, _)| *is_given) {
            Some((_, given)) => Err(TlsError::Incomplete {
                given,
                missing: flags.ca,
            }),
            None => Ok(ClientTransport::plaintext()),
        };
    };
    let mut config = ClientTlsConfig::new()
        .ca_certificate(read_ca(flags.ca, ca)?)
        .timeout(HANDSHAKE_TIMEOUT);
    if let Some(identity) = read_identity((flags.cert, files.cert), (flags.key, files.key))? {
        config = config.identity(identity);
    }
    if let Some(domain) = files.domain {
        rustls::pki_types::ServerName::try_from(domain).map_err(|error| TlsError::Refused {
            flags: flags.domain.to_owned(),
            reason: format!("{domain:?} is not a host name or IP address: {error}"),
        })?;
    }
    // Builds the rustls connector now, so a client key that is not its
    // certificate's fails at start rather than at the first connection.
    Endpoint::from_static("https://localhost")
        .tls_config(config.clone())
        .map_err(|error| TlsError::Refused {
            flags: format!("{}, {}, {}", flags.ca, flags.cert, flags.key),
            reason: error_chain(&error),
        })?;
    Ok(ClientTransport {
        tls: Some(ClientTls {
            config,
            domain: files.domain.map(str::to_owned),
        }),
    })
}

/// How a client reaches servers: plaintext h2c, or TLS verified against
/// the configured CA. Makes every endpoint the client dials, so that
/// endpoints made later (replicas found by a refresh) are made the same way.
#[derive(Debug, Clone, Default)]
pub struct ClientTransport {
    tls: Option<ClientTls>,
}

#[derive(Debug, Clone)]
struct ClientTls {
    /// Without a domain: each endpoint sets its own.
    config: ClientTlsConfig,
    /// The name every server's certificate must carry, when configured.
    domain: Option<String>,
}

/// An address a client cannot dial.
#[derive(Debug, thiserror::Error)]
pub enum EndpointError {
    #[error("{target:?} is not HOST:PORT or a URL: {reason}")]
    NotAnAddress { target: String, reason: String },
    #[error(
        "{target:?} asks for https:// but no TLS CA was given to verify the \
         server with (--gateway-tls-ca, --backend-tls-ca)"
    )]
    HttpsWithoutCa { target: String },
    #[error("TLS towards {target:?}: {reason}")]
    Tls { target: String, reason: String },
}

impl ClientTransport {
    /// Plaintext h2c, as without any TLS flag.
    pub fn plaintext() -> Self {
        Self::default()
    }

    pub fn is_tls(&self) -> bool {
        self.tls.is_some()
    }

    /// `https` with TLS, `http` without.
    pub fn scheme(&self) -> &'static str {
        if self.is_tls() { "https" } else { "http" }
    }

    /// An endpoint for `target`: `HOST:PORT`, or a URL. With TLS the
    /// connection is https whatever scheme the URL says (so the default
    /// `http://` addresses need no change); without, an `https://` URL is
    /// refused, there being no CA to verify the server with.
    pub fn endpoint(&self, target: &str) -> Result<Endpoint, EndpointError> {
        let not_an_address = |reason: String| EndpointError::NotAnAddress {
            target: target.to_owned(),
            reason,
        };
        let (scheme, rest) = match target.split_once("://") {
            Some((scheme, rest)) => (Some(scheme), rest),
            None => (None, target),
        };
        match scheme {
            None | Some("http") => {}
            Some("https") if self.is_tls() => {}
            Some("https") => {
                return Err(EndpointError::HttpsWithoutCa {
                    target: target.to_owned(),
                });
            }
            Some(other) => return Err(not_an_address(format!("unknown scheme {other:?}"))),
        }
        let authority = rest.split('/').next().unwrap_or_default();
        let host = host_of(authority)
            .ok_or_else(|| not_an_address("expected HOST:PORT".to_owned()))?
            .to_owned();
        self.build(target, format!("{}://{rest}", self.scheme()), &host)
    }

    /// An endpoint for `addr`, one of the addresses `name` (`HOST:PORT`)
    /// resolved to. With TLS the server's certificate must carry the host
    /// of `name` (or the configured domain), not the resolved IP: replicas
    /// behind one DNS name share one certificate.
    pub fn endpoint_at(&self, addr: SocketAddr, name: &str) -> Result<Endpoint, EndpointError> {
        let host = host_of(name).unwrap_or(name).to_owned();
        self.build(name, format!("{}://{addr}", self.scheme()), &host)
    }

    fn build(&self, target: &str, uri: String, host: &str) -> Result<Endpoint, EndpointError> {
        let endpoint = Endpoint::from_shared(uri).map_err(|error| EndpointError::NotAnAddress {
            target: target.to_owned(),
            reason: error_chain(&error),
        })?;
        let Some(tls) = &self.tls else {
            return Ok(endpoint);
        };
        let domain = tls.domain.as_deref().unwrap_or(host);
        endpoint
            .tls_config(tls.config.clone().domain_name(domain))
            .map_err(|error| EndpointError::Tls {
                target: target.to_owned(),
                reason: error_chain(&error),
            })
    }
}

/// The host of `HOST:PORT` (brackets of an IPv6 literal removed); `None`
/// without a port.
fn host_of(authority: &str) -> Option<&str> {
    let (host, port) = authority.rsplit_once(':')?;
    if port.is_empty() || !port.bytes().all(|b| b.is_ascii_digit()) || host.is_empty() {
        return None;
    }
    Some(
        host.strip_prefix('[')
            .and_then(|h| h.strip_suffix(']'))
            .unwrap_or(host),
    )
}

fn read(flag: &'static str, path: &Path) -> Result<Vec<u8>, TlsError> {
    std::fs::read(path).map_err(|source| TlsError::Unreadable {
        flag,
        path: path.to_owned(),
        source,
    })
}

fn malformed(flag: &'static str, path: &Path, reason: impl Into<String>) -> TlsError {
    TlsError::Malformed {
        flag,
        path: path.to_owned(),
        reason: reason.into(),
    }
}

/// Every CERTIFICATE section of a PEM file; at least one.
fn read_certificates(
    flag: &'static str,
    path: &Path,
) -> Result<(Vec<u8>, Vec<CertificateDer<'static>>), TlsError> {
    let pem = read(flag, path)?;
    let certificates = CertificateDer::pem_slice_iter(&pem)
        .collect::<Result<Vec<_>, pem::Error>>()
        .map_err(|error| malformed(flag, path, format!("not PEM: {error}")))?;
    if certificates.is_empty() {
        return Err(malformed(flag, path, "no CERTIFICATE section in the file"));
    }
    Ok((pem, certificates))
}

/// CA certificates, each one a usable trust anchor: a certificate rustls
/// cannot parse would otherwise be skipped silently, leaving a client
/// that trusts nothing.
fn read_ca(flag: &'static str, path: &Path) -> Result<Certificate, TlsError> {
    let (pem, certificates) = read_certificates(flag, path)?;
    let mut roots = RootCertStore::empty();
    for (index, certificate) in certificates.into_iter().enumerate() {
        roots.add(certificate).map_err(|error| {
            malformed(
                flag,
                path,
                format!("certificate {} is not a usable CA: {error}", index + 1),
            )
        })?;
    }
    Ok(Certificate::from_pem(pem))
}

/// A certificate chain and its key, from both flags or neither (`None`);
/// one without the other is refused naming both.
fn read_identity(
    (cert_flag, cert): (&'static str, Option<&Path>),
    (key_flag, key): (&'static str, Option<&Path>),
) -> Result<Option<Identity>, TlsError> {
    let (cert, key) = match (cert, key) {
        (None, None) => return Ok(None),
        (Some(cert), Some(key)) => (cert, key),
        (Some(_), None) => {
            return Err(TlsError::Incomplete {
                given: cert_flag,
                missing: key_flag,
            });
        }
        (None, Some(_)) => {
            return Err(TlsError::Incomplete {
                given: key_flag,
                missing: cert_flag,
            });
        }
    };
    let (cert_pem, _) = read_certificates(cert_flag, cert)?;
    let key_pem = read(key_flag, key)?;
    PrivateKeyDer::from_pem_slice(&key_pem).map_err(|error| {
        malformed(
            key_flag,
            key,
            match error {
                pem::Error::NoItemsFound => "no PRIVATE KEY section in the file".to_owned(),
                other => format!("not a PEM private key: {other}"),
            },
        )
    })?;
    Ok(Some(Identity::from_pem(cert_pem, key_pem)))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Flags {
        #[command(flatten)]
        server: ServerTlsArgs,
        #[command(flatten)]
        backend: BackendTlsArgs,
        #[command(flatten)]
        gateway: GatewayTlsArgs,
    }

    fn parse(flags: &[&str]) -> Flags {
        Flags::try_parse_from(std::iter::once("test").chain(flags.iter().copied())).unwrap()
    }

    fn write(dir: &tempfile::TempDir, name: &str, text: &str) -> String {
        let path = dir.path().join(name);
        std::fs::write(&path, text).unwrap();
        path.display().to_string()
    }

    /// Base64 that decodes, inside certificate armour, to bytes that are no
    /// certificate.
    const NOT_A_CERTIFICATE: &str =
        "-----BEGIN CERTIFICATE-----\naGVsbG8gd29ybGQ=\n-----END CERTIFICATE-----\n";
    const NOT_A_KEY: &str =
        "-----BEGIN PRIVATE KEY-----\naGVsbG8gd29ybGQ=\n-----END PRIVATE KEY-----\n";

    #[test]
    fn no_flags_is_plaintext() {
        let flags = parse(&[]);
        assert!(flags.server.load().unwrap().is_none());
        let backend = flags.backend.load().unwrap();
        assert!(!backend.is_tls());
        assert_eq!(backend.scheme(), "http");
        assert!(!flags.gateway.load().unwrap().is_tls());
    }

    #[test]
    fn a_certificate_without_its_key_or_the_reverse_names_the_missing_flag() {
        let cases: [(&[&str], &str); 4] = [
            (&["--tls-cert", "c.pem"], "--tls-cert needs --tls-key"),
            (&["--tls-key", "k.pem"], "--tls-key needs --tls-cert"),
            (
                &["--tls-client-ca", "ca.pem"],
                "--tls-client-ca needs --tls-cert and --tls-key",
            ),
            (
                &["--tls-cert", "c.pem", "--tls-client-ca", "ca.pem"],
                "--tls-cert needs --tls-key",
            ),
        ];
        for (flags, expected) in cases {
            let error = parse(flags).server.load().unwrap_err().to_string();
            assert!(error.contains(expected), "{flags:?}: {error}");
        }
    }

    #[test]
    fn client_flags_without_a_ca_or_half_an_identity_are_refused() {
        let cases: [(&[&str], &str); 5] = [
            (
                &["--backend-tls-domain", "policy"],
                "--backend-tls-domain needs --backend-tls-ca",
            ),
            (
                &["--backend-tls-cert", "c.pem", "--backend-tls-key", "k.pem"],
                "--backend-tls-cert needs --backend-tls-ca",
            ),
            (
                &["--gateway-tls-key", "k.pem"],
                "--gateway-tls-key needs --gateway-tls-ca",
            ),
            (
                &[
                    "--gateway-tls-ca",
                    "missing-ca.pem",
                    "--gateway-tls-cert",
                    "c.pem",
                ],
                "--gateway-tls-ca missing-ca.pem: cannot read",
            ),
            (
                &["--backend-tls-ca", "missing-ca.pem"],
                "--backend-tls-ca missing-ca.pem: cannot read",
            ),
        ];
        for (flags, expected) in cases {
            let parsed = parse(flags);
            let error = parsed
                .backend
                .load()
                .and_then(|_| parsed.gateway.load())
                .unwrap_err()
                .to_string();
            assert!(error.contains(expected), "{flags:?}: {error}");
        }
    }

    #[test]
    fn unreadable_and_malformed_files_name_their_flag() {
        let dir = tempfile::tempdir().unwrap();
        let garbage = write(&dir, "garbage.pem", "not pem at all\n");
        let not_cert = write(&dir, "not-cert.pem", NOT_A_CERTIFICATE);
        let not_key = write(&dir, "not-key.pem", NOT_A_KEY);
        let truncated = write(
            &dir,
            "truncated.pem",
            "-----BEGIN CERTIFICATE-----\naGVsbG8=\n",
        );
        let missing = dir.path().join("missing.pem").display().to_string();

        let cases: Vec<(Vec<&str>, String)> = vec![
            (
                vec!["--tls-cert", &missing, "--tls-key", &garbage],
                format!("--tls-cert {missing}: cannot read"),
            ),
            (
                vec!["--tls-cert", &garbage, "--tls-key", &garbage],
                format!("--tls-cert {garbage}: no CERTIFICATE section"),
            ),
            (
                vec!["--tls-cert", &truncated, "--tls-key", &garbage],
                format!("--tls-cert {truncated}: not PEM"),
            ),
            (
                vec!["--tls-cert", &not_cert, "--tls-key", &garbage],
                format!("--tls-key {garbage}: no PRIVATE KEY section"),
            ),
            (
                vec!["--tls-cert", &not_cert, "--tls-key", &not_cert],
                format!("--tls-key {not_cert}: no PRIVATE KEY section"),
            ),
            // Both sections present, neither parses: rustls says so at start.
            (
                vec!["--tls-cert", &not_cert, "--tls-key", &not_key],
                "--tls-cert, --tls-key, --tls-client-ca:".to_owned(),
            ),
        ];
        for (flags, expected) in cases {
            let error = parse(&flags).server.load().unwrap_err().to_string();
            assert!(error.starts_with(&expected), "{flags:?}: {error}");
        }

        for (flag, name) in [
            ("--backend-tls-ca", &garbage),
            ("--backend-tls-ca", &not_cert),
        ] {
            let error = parse(&[flag, name]).backend.load().unwrap_err().to_string();
            assert!(error.starts_with(&format!("{flag} {name}: ")), "{error}");
        }
        let error = parse(&["--backend-tls-ca", &not_cert])
            .backend
            .load()
            .unwrap_err()
            .to_string();
        assert!(error.contains("not a usable CA"), "{error}");
    }

    #[test]
    fn hosts_and_schemes_of_targets() {
        assert_eq!(host_of("policy:50054"), Some("policy"));
        assert_eq!(host_of("[::1]:50054"), Some("::1"));
        assert_eq!(host_of("127.0.0.1:1"), Some("127.0.0.1"));
        assert_eq!(host_of("policy"), None);
        assert_eq!(host_of(":50054"), None);
        assert_eq!(host_of("policy:port"), None);

        let plain = ClientTransport::plaintext();
        let endpoint = plain.endpoint("http://127.0.0.1:50050").unwrap();
        assert_eq!(endpoint.uri().to_string(), "http://127.0.0.1:50050/");
        let endpoint = plain.endpoint("gateway:50050").unwrap();
        assert_eq!(endpoint.uri().to_string(), "http://gateway:50050/");
        let endpoint = plain
            .endpoint_at(SocketAddr::from(([10, 0, 0, 7], 50054)), "policy:50054")
            .unwrap();
        assert_eq!(endpoint.uri().to_string(), "http://10.0.0.7:50054/");
        assert!(matches!(
            plain.endpoint("https://gateway:50050"),
            Err(EndpointError::HttpsWithoutCa { .. })
        ));
        assert!(matches!(
            plain.endpoint("ftp://gateway:50050"),
            Err(EndpointError::NotAnAddress { .. })
        ));
        assert!(matches!(
            plain.endpoint("no port here"),
            Err(EndpointError::NotAnAddress { .. })
        ));
    }
}
