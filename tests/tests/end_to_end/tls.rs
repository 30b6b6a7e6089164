//! TLS between the parts, with a CA and certificates made here: a TLS
//! service answers TLS clients (health, reflection and metrics included)
//! and fails plaintext ones at once; with `--tls-client-ca` only clients
//! holding a certificate from that CA get in; a key that is not the
//! certificate's stops the start; and a whole step runs through a gateway
//! whose backends, and itself, serve mutual TLS, from the test's client and
//! from an edge agent.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use cordvip_bundle::testing::runtime_or_skip;
use cordvip_e2e::scripted_gateway::{RunningAgent, test_agent_flags};
use cordvip_e2e::stack::{CUP, Stack, StackTls, observation};
use cordvip_e2e::{PointCloudServer, free_port, http_get, joints_all, reflected_services};
use cordvip_proto::convert::{Tensor, encode_f32};
use cordvip_proto::v1;
use cordvip_proto::v1::point_cloud_service_client::PointCloudServiceClient;
use cordvip_rpc::{ClientTransport, GatewayTlsArgs};
use nalgebra::Isometry3;
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};
use tonic::transport::Endpoint;
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

/// The only name on the servers' certificate: clients dialling 127.0.0.1
/// must say which name to verify (`--*-tls-domain`).
const SERVER_NAME: &str = "localhost";

/// A refused or failed connection must end well within this; a hang fails.
const NO_HANG: Duration = Duration::from_secs(15);

/// A certificate and its key, as PEM files.
struct Issued {
    cert: PathBuf,
    key: PathBuf,
}

/// A CA, the servers' certificate and a client's, all signed by it, and
/// another CA with a client certificate of its own; PEM files in a
/// temporary folder.
struct Pki {
    ca: PathBuf,
    other_ca: PathBuf,
    server: Issued,
    client: Issued,
    stranger: Issued,
    _dir: tempfile::TempDir,
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

fn new_ca(name: &str) -> (String, Issuer<'static, KeyPair>) {
    let mut params = CertificateParams::new(Vec::<String>::new()).unwrap();
    params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    params.distinguished_name.push(DnType::CommonName, name);
    let key = KeyPair::generate().unwrap();
    let cert = params.self_signed(&key).unwrap();
    (cert.pem(), Issuer::new(params, key))
}

fn issue(
    dir: &Path,
    name: &str,
    sans: &[&str],
    usage: ExtendedKeyUsagePurpose,
    issuer: &Issuer<'_, KeyPair>,
) -> Issued {
    let sans: Vec<String> = sans.iter().map(|s| (*s).to_owned()).collect();
    let mut params = CertificateParams::new(sans).unwrap();
    params.distinguished_name.push(DnType::CommonName, name);
    params.extended_key_usages = vec![usage];
    let key = KeyPair::generate().unwrap();
    let cert = params.signed_by(&key, issuer).unwrap();
    Issued {
        cert: write(dir, &format!("{name}.crt"), &cert.pem()),
        key: write(dir, &format!("{name}.key"), &key.serialize_pem()),
    }
}

impl Pki {
    fn new() -> Self {
        let dir = tempfile::tempdir().unwrap();
        let (ca_pem, ca) = new_ca("cordvip test CA");
        let (other_ca_pem, other_ca) = new_ca("another CA");
        let server = issue(
            dir.path(),
            "server",
            &[SERVER_NAME],
            ExtendedKeyUsagePurpose::ServerAuth,
            &ca,
        );
        let client = issue(
            dir.path(),
            "client",
            &["edge"],
            ExtendedKeyUsagePurpose::ClientAuth,
            &ca,
        );
        let stranger = issue(
            dir.path(),
            "stranger",
            &["edge"],
            ExtendedKeyUsagePurpose::ClientAuth,
            &other_ca,
        );
        Self {
            ca: write(dir.path(), "ca.crt", &ca_pem),
            other_ca: write(dir.path(), "other-ca.crt", &other_ca_pem),
            server,
            client,
            stranger,
            _dir: dir,
        }
    }

    /// `--tls-cert`, `--tls-key` and, for mutual TLS, `--tls-client-ca`.
    fn server_flags(&self, mutual: bool) -> Vec<String> {
        let mut flags = vec![
            "--tls-cert".to_owned(),
            path(&self.server.cert),
            "--tls-key".to_owned(),
            path(&self.server.key),
        ];
        if mutual {
            flags.extend(["--tls-client-ca".to_owned(), path(&self.ca)]);
        }
        flags
    }

    /// A client trusting the CA, verifying `domain`, presenting `identity`.
    fn client(&self, domain: Option<&str>, identity: Option<&Issued>) -> ClientTransport {
        GatewayTlsArgs {
            ca: Some(self.ca.clone()),
            domain: domain.map(str::to_owned),
            cert: identity.map(|i| i.cert.clone()),
            key: identity.map(|i| i.key.clone()),
        }
        .load()
        .unwrap()
    }
}

fn path(path: &Path) -> String {
    path.display().to_string()
}

/// Why a health check got no status.
#[derive(Debug)]
enum Failed {
    Connect(tonic::transport::Error),
    Call(tonic::Status),
}

impl Failed {
    /// The connection failed under the call (a refused handshake), as
    /// opposed to a server answering with an error status. Which of the two
    /// steps notices depends on timing, so both count.
    fn is_transport(&self) -> bool {
        match self {
            Failed::Connect(_) => true,
            Failed::Call(status) => std::error::Error::source(status)
                .is_some_and(|source| source.is::<tonic::transport::Error>()),
        }
    }

    /// The whole error, causes included.
    fn describe(&self) -> String {
        let error: &(dyn std::error::Error + 'static) = match self {
            Failed::Connect(error) => error,
            Failed::Call(status) => status,
        };
        format!("{error:?}: {}", cordvip_rpc::error_chain(error))
    }
}

/// One health check of the whole server over `endpoint`: its status, or
/// why the connection or the call failed. Fails the test on a hang.
async fn health(endpoint: Endpoint) -> Result<i32, Failed> {
    let asked = async {
        let channel = endpoint
            .connect_timeout(Duration::from_secs(5))
            .connect()
            .await
            .map_err(Failed::Connect)?;
        HealthClient::new(channel)
            .check(HealthCheckRequest {
                service: String::new(),
            })
            .await
            .map(|reply| reply.into_inner().status)
            .map_err(Failed::Call)
    };
    tokio::time::timeout(NO_HANG, asked)
        .await
        .expect("the server answers or refuses, never hangs")
}

/// The server refuses the connection: a transport failure, whose causes
/// mention `expected` when given.
async fn assert_refused(endpoint: Endpoint, expected: Option<&str>) {
    match health(endpoint).await {
        Ok(status) => panic!("answered {status} instead of refusing"),
        Err(failed) => {
            let text = failed.describe();
            assert!(failed.is_transport(), "not a transport failure: {text}");
            if let Some(expected) = expected {
                assert!(text.contains(expected), "{expected:?} not in {text}");
            }
        }
    }
}

async fn assert_serving(endpoint: Endpoint) {
    match health(endpoint).await {
        Ok(status) => assert_eq!(status, ServingStatus::Serving as i32),
        Err(failed) => panic!("no health status: {}", failed.describe()),
    }
}

fn flags(owned: &[String]) -> Vec<&str> {
    owned.iter().map(String::as_str).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_tls_service_answers_tls_clients_and_fails_plaintext_ones() {
    let pki = Pki::new();
    let metrics_addr = SocketAddr::from(([127, 0, 0, 1], free_port()));
    let metrics_listen = metrics_addr.to_string();
    let mut server_flags = pki.server_flags(false);
    server_flags.extend(["--metrics-listen".to_owned(), metrics_listen]);
    let client = pki.client(Some(SERVER_NAME), None);
    let mut server = PointCloudServer::start_over(&flags(&server_flags), client.clone()).await;
    assert_eq!(server.endpoint(), format!("https://{}", server.addr));
    server.wait_serving(cordvip_pointcloud::SERVICE_NAME).await;
    let target = server.addr.to_string();

    // The service itself, health and reflection, all over TLS.
    let channel = server.channel().await;
    let reply = PointCloudServiceClient::new(channel.clone())
        .hand_cloud(v1::HandCloudRequest {
            joint_positions: Some(encode_f32(&[22], &joints_all(0.1))),
            mode: 0,
            num_points: 64,
        })
        .await
        .unwrap()
        .into_inner();
    let cloud = Tensor::decode("points", reply.points.as_ref()).unwrap();
    assert_eq!(cloud.shape, [1, 64, 3]);
    assert_serving(client.endpoint(&target).unwrap()).await;
    let names = reflected_services(channel).await;
    assert!(
        names.iter().any(|n| n == cordvip_pointcloud::SERVICE_NAME),
        "{names:?}"
    );

    // The metrics layer counted the TLS call; /metrics stays plain HTTP.
    let metrics = http_get(metrics_addr, "/metrics").await;
    let counted = format!(
        "rpc_requests_total{{service=\"{}\",method=\"cordvip.v1.PointCloudService/HandCloud\",code=\"Ok\"}} 1",
        cordvip_pointcloud::TELEMETRY_NAME
    );
    assert!(
        metrics.contains(&counted),
        "missing {counted:?} in\n{metrics}"
    );

    // Plaintext to a TLS server: a transport error at once, not a hang.
    let plaintext = ClientTransport::plaintext().endpoint(&target).unwrap();
    assert_refused(plaintext, None).await;

    // TLS still verifies: the address is not the certificate's name, and
    // a client trusting another CA does not trust this server.
    let by_address = pki.client(None, None).endpoint(&target).unwrap();
    assert_refused(by_address, Some("NotValidForName")).await;
    let other_ca = GatewayTlsArgs {
        ca: Some(pki.other_ca.clone()),
        domain: Some(SERVER_NAME.to_owned()),
        ..GatewayTlsArgs::default()
    }
    .load()
    .unwrap();
    assert_refused(other_ca.endpoint(&target).unwrap(), Some("UnknownIssuer")).await;
    server.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_a_client_ca_only_clients_with_its_certificates_get_in() {
    let pki = Pki::new();
    let member = pki.client(Some(SERVER_NAME), Some(&pki.client));
    let mut server =
        PointCloudServer::start_over(&flags(&pki.server_flags(true)), member.clone()).await;
    server.wait_serving(cordvip_pointcloud::SERVICE_NAME).await;
    let target = server.addr.to_string();

    assert_serving(member.endpoint(&target).unwrap()).await;

    // Refused in the handshake: the server's alert reaches the client.
    let anonymous = pki.client(Some(SERVER_NAME), None);
    assert_refused(anonymous.endpoint(&target).unwrap(), None).await;
    let stranger = pki.client(Some(SERVER_NAME), Some(&pki.stranger));
    assert_refused(stranger.endpoint(&target).unwrap(), None).await;
    let plaintext = ClientTransport::plaintext().endpoint(&target).unwrap();
    assert_refused(plaintext, None).await;

    // The refusals left the server serving its members.
    assert_serving(member.endpoint(&target).unwrap()).await;
    server.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_key_that_is_not_the_certificates_stops_the_start() {
    let pki = Pki::new();
    let wrong_key = [
        "--tls-cert".to_owned(),
        path(&pki.server.cert),
        "--tls-key".to_owned(),
        path(&pki.client.key),
    ];
    let server =
        PointCloudServer::start_over(&flags(&wrong_key), ClientTransport::plaintext()).await;
    let error = tokio::time::timeout(NO_HANG, server.stop())
        .await
        .expect("the start fails at once")
        .unwrap_err()
        .to_string();
    assert!(error.contains("--tls-cert, --tls-key"), "{error}");

    let missing_key = ["--tls-cert".to_owned(), path(&pki.server.cert)];
    let server =
        PointCloudServer::start_over(&flags(&missing_key), ClientTransport::plaintext()).await;
    let error = tokio::time::timeout(NO_HANG, server.stop())
        .await
        .expect("the start fails at once")
        .unwrap_err()
        .to_string();
    assert!(error.contains("--tls-cert needs --tls-key"), "{error}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_step_runs_through_a_gateway_whose_backends_all_serve_mutual_tls() {
    let Some(runtime) = runtime_or_skip() else {
        return;
    };
    let pki = Pki::new();
    let tls = StackTls {
        server_flags: pki.server_flags(true),
        client: pki.client(Some(SERVER_NAME), Some(&pki.client)),
    };
    let (ca, cert, key) = (path(&pki.ca), path(&pki.client.cert), path(&pki.client.key));
    // The backends are dialled by address; their certificate carries only
    // SERVER_NAME, so without --backend-tls-domain no step would run.
    let backend_tls = [
        "--backend-tls-ca",
        &ca,
        "--backend-tls-domain",
        SERVER_NAME,
        "--backend-tls-cert",
        &cert,
        "--backend-tls-key",
        &key,
    ];
    let stack = Stack::start_with_tls(&runtime, 2, &backend_tls, &tls).await;
    let mut gateway = stack.client().await;
    stack.register_cup(&mut gateway).await;
    let reply = gateway
        .act(v1::ActRequest {
            observations: vec![observation("tls", 1, 0.1, -0.1)],
        })
        .await
        .unwrap()
        .into_inner();
    let actions = Tensor::decode("actions", reply.chunk.unwrap().actions.as_ref()).unwrap();
    assert_eq!(actions.shape, [8, 22]);
    let stages: Vec<&str> = reply.timings.iter().map(|t| t.stage.as_str()).collect();
    for stage in ["pointcloud", "encoder_frames", "policy"] {
        assert!(stages.contains(&stage), "{stage} missing from {stages:?}");
    }

    // The edge agent over TLS, its default-style http:// URL upgraded by
    // --gateway-tls-ca.
    let url = format!("http://{}", stack.gateway.addr);
    let agent_flags = test_agent_flags(
        &url,
        &[
            "--gateway-tls-ca",
            &ca,
            "--gateway-tls-domain",
            SERVER_NAME,
            "--gateway-tls-cert",
            &cert,
            "--gateway-tls-key",
            &key,
        ],
    );
    let cup_in_base = Isometry3::translation(-0.1, -0.5, 0.2);
    let agent = RunningAgent::start(&agent_flags, |cell| cell.with_object(CUP, cup_in_base));
    let start = agent.cell.position_rad().unwrap();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(20);
    while agent.cell.position_rad().unwrap() == start && tokio::time::Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let report = agent.stop().await;
    assert_eq!(report.session.connect_failures, 0, "{:?}", report.session);
    assert_eq!(report.session.sessions_accepted, 1, "{:?}", report.session);
    assert!(report.session.chunks_received >= 1, "{:?}", report.session);
}
