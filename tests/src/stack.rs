//! The whole served stack on loopback: point-cloud, encoder, N policy
//! replicas and the gateway in front of them, over a tiny real bundle (or,
//! for benchmarks, an exported one).

use std::path::Path;

use cordvip_bundle::Manifest;
use cordvip_bundle::testing::TinySpec;
use cordvip_proto::convert::encode_pose;
use cordvip_proto::v1;
use cordvip_proto::v1::gateway_client::GatewayClient;
use cordvip_rpc::ClientTransport;
use nalgebra::Isometry3;
use tonic::transport::Channel;

use crate::{
    CUP_OBJ, PointCloudServer, TestServer, model_flags, parse_flags, start_encoder_over,
    start_policy_over, tiny_bundle,
};

pub type GatewayServer = TestServer<cordvip_gateway::ServeError>;

/// Starts the gateway with `flags` and waits until it is SERVING (it saw
/// the encoder and policy answer for the same model).
pub async fn start_gateway(flags: &[String]) -> GatewayServer {
    start_gateway_over(flags, ClientTransport::plaintext()).await
}

/// [`start_gateway`] for a gateway the tests reach over `transport`.
pub async fn start_gateway_over(flags: &[String], transport: ClientTransport) -> GatewayServer {
    let mut server = spawn_gateway_over(flags, transport).await;
    server.wait_serving(cordvip_gateway::SERVICE_NAME).await;
    server
}

/// Starts the gateway with `flags` without waiting for it to turn SERVING,
/// for tests of a gateway that must not.
pub async fn spawn_gateway_over(flags: &[String], transport: ClientTransport) -> GatewayServer {
    let config: cordvip_gateway::GatewayConfig = parse_flags("gateway", flags);
    TestServer::spawn_over(transport, |listener, stopped| {
        cordvip_gateway::serve(listener, config, async {
            let _ = stopped.await;
        })
    })
    .await
}

/// The servers of a stack and what describes the model they serve: the
/// tiny bundle's spec (the tests' stack) or an exported bundle's manifest.
pub struct Stack<Model = TinySpec> {
    pub spec: Model,
    pub pointcloud: PointCloudServer,
    pub encoder: TestServer<cordvip_encoder::ServeError>,
    pub policies: Vec<TestServer<cordvip_policy::ServeError>>,
    pub gateway: GatewayServer,
    /// The tiny bundle's folder, removed with the stack; `None` for a
    /// bundle the caller owns.
    _bundle: Option<tempfile::TempDir>,
}

/// The object every stack test registers.
pub const CUP: &str = "cup";
/// The object id of the pose-tracking stack tests' L-block.
pub const L_BLOCK: &str = "l_block";

/// TLS of a whole test stack: every server (stages and gateway) gets
/// `server_flags` (`--tls-cert`, `--tls-key`, ...) and the tests reach each
/// over `client`. The default is plaintext everywhere.
#[derive(Debug, Clone, Default)]
pub struct StackTls {
    pub server_flags: Vec<String>,
    pub client: ClientTransport,
}

impl Stack {
    /// A stack with `policy_replicas` policy servers and `gateway_flags`
    /// added to the gateway's backend addresses.
    pub async fn start(
        runtime: &cordvip_bundle::RuntimeConfig,
        policy_replicas: usize,
        gateway_flags: &[&str],
    ) -> Self {
        Self::start_with_tls(
            runtime,
            policy_replicas,
            gateway_flags,
            &StackTls::default(),
        )
        .await
    }

    /// [`Self::start`] with every server serving `tls`; the gateway's own
    /// TLS towards its backends (`--backend-tls-*`) is in `gateway_flags`.
    pub async fn start_with_tls(
        runtime: &cordvip_bundle::RuntimeConfig,
        policy_replicas: usize,
        gateway_flags: &[&str],
        tls: &StackTls,
    ) -> Self {
        let spec = TinySpec::default();
        let bundle = tiny_bundle(&spec);
        let servers =
            Servers::start(runtime, bundle.path(), policy_replicas, gateway_flags, tls).await;
        servers.into_stack(spec, Some(bundle))
    }
}

impl Stack<Manifest> {
    /// A plaintext stack over the exported bundle in `bundle` (which must
    /// outlive the stack), its manifest read from there.
    pub async fn start_on_bundle(
        runtime: &cordvip_bundle::RuntimeConfig,
        bundle: &Path,
        policy_replicas: usize,
        gateway_flags: &[&str],
    ) -> Self {
        let manifest = Manifest::read_dir(bundle).expect("read the bundle's manifest");
        let servers = Servers::start(
            runtime,
            bundle,
            policy_replicas,
            gateway_flags,
            &StackTls::default(),
        )
        .await;
        servers.into_stack(manifest, None)
    }
}

/// The stack's servers before they are paired with their model.
struct Servers {
    pointcloud: PointCloudServer,
    encoder: TestServer<cordvip_encoder::ServeError>,
    policies: Vec<TestServer<cordvip_policy::ServeError>>,
    gateway: GatewayServer,
}

impl Servers {
    async fn start(
        runtime: &cordvip_bundle::RuntimeConfig,
        bundle: &Path,
        policy_replicas: usize,
        gateway_flags: &[&str],
        tls: &StackTls,
    ) -> Self {
        let server_flags: Vec<&str> = tls.server_flags.iter().map(String::as_str).collect();
        let model = || model_flags(bundle, runtime, &server_flags);
        let pointcloud = PointCloudServer::start_over(&server_flags, tls.client.clone()).await;
        let encoder = start_encoder_over(&model(), tls.client.clone()).await;
        let mut policies = Vec::new();
        for _ in 0..policy_replicas {
            policies.push(start_policy_over(&model(), tls.client.clone()).await);
        }
        let policy_addrs: Vec<String> = policies.iter().map(|p| p.addr.to_string()).collect();
        let mut flags = vec![
            "--pointcloud".to_owned(),
            pointcloud.addr.to_string(),
            "--encoder".to_owned(),
            encoder.addr.to_string(),
            "--policy".to_owned(),
            policy_addrs.join(","),
            "--discovery-refresh-secs".to_owned(),
            "0.2".to_owned(),
        ];
        flags.extend(gateway_flags.iter().map(|s| (*s).to_owned()));
        flags.extend(tls.server_flags.iter().cloned());
        let gateway = start_gateway_over(&flags, tls.client.clone()).await;
        Self {
            pointcloud,
            encoder,
            policies,
            gateway,
        }
    }

    fn into_stack<Model>(self, spec: Model, bundle: Option<tempfile::TempDir>) -> Stack<Model> {
        Stack {
            spec,
            pointcloud: self.pointcloud,
            encoder: self.encoder,
            policies: self.policies,
            gateway: self.gateway,
            _bundle: bundle,
        }
    }
}

impl Stack {
    /// A stack of one policy replica whose gateway also dials `late` (policy
    /// addresses the test bound, served later or never), with a 1 s call
    /// timeout and no rate limit; the cup registered. Returns a client.
    pub async fn with_late_policies(
        runtime: &cordvip_bundle::RuntimeConfig,
        late: &str,
    ) -> (Self, GatewayClient<Channel>) {
        let flags = [
            "--policy",
            late,
            "--call-timeout-ms",
            "1000",
            "--rate-limit-per-sec",
            "0",
        ];
        let stack = Self::start(runtime, 1, &flags).await;
        let mut gateway = stack.client().await;
        stack.register_cup(&mut gateway).await;
        (stack, gateway)
    }

    /// A tiny bundle of this stack's spec whose manifest names another
    /// model (`tiny-test-0002`).
    pub fn other_model_bundle(&self) -> tempfile::TempDir {
        let bundle = tiny_bundle(&self.spec);
        let mut other = self.spec.manifest();
        other.model_id = "tiny-test-0002".into();
        cordvip_bundle::testing::write_manifest(bundle.path(), &other)
            .expect("write the other model's manifest");
        bundle
    }
}

impl<Model> Stack<Model> {
    pub async fn client(&self) -> GatewayClient<Channel> {
        GatewayClient::new(self.gateway.channel().await)
    }

    /// Registers the demo cup through the gateway.
    pub async fn register_cup(
        &self,
        client: &mut GatewayClient<Channel>,
    ) -> v1::RegisterObjectReply {
        client
            .register_object(v1::RegisterObjectRequest {
                model: Some(cup_model()),
            })
            .await
            .expect("register the cup")
            .into_inner()
    }

    /// Registers the pose-tracking tests' L-block ([`L_BLOCK`]) through the
    /// gateway.
    pub async fn register_l_block(&self, client: &mut GatewayClient<Channel>) {
        client
            .register_object(v1::RegisterObjectRequest {
                model: Some(cordvip_pose_tracker::testing::l_block_model(L_BLOCK)),
            })
            .await
            .expect("register the block");
    }
}

/// One message of an edge agent's Session stream.
pub fn to_gateway(message: v1::edge_to_gateway::Message) -> v1::EdgeToGateway {
    v1::EdgeToGateway {
        message: Some(message),
    }
}

/// Opens a Session stream whose first message is `first` (a hello, or
/// anything a test wants the gateway to see first); returns the sender of
/// further messages and the gateway's replies.
pub async fn open_session(
    gateway: &mut GatewayClient<Channel>,
    first: v1::edge_to_gateway::Message,
) -> (
    tokio::sync::mpsc::Sender<v1::EdgeToGateway>,
    tonic::Streaming<v1::GatewayToEdge>,
) {
    let (send, outgoing) = tokio::sync::mpsc::channel(8);
    send.send(to_gateway(first))
        .await
        .expect("the stream's first message");
    let incoming = gateway
        .session(tokio_stream::wrappers::ReceiverStream::new(outgoing))
        .await
        .expect("open the Session stream")
        .into_inner();
    (send, incoming)
}

/// The hello of session `edge-1`, episode `episode-1`, from the start.
pub fn hello() -> v1::edge_to_gateway::Message {
    v1::edge_to_gateway::Message::Hello(v1::SessionHello {
        session_id: "edge-1".into(),
        robot_id: "ur5-leap".into(),
        episode_id: "episode-1".into(),
        last_sent_seq: 0,
    })
}

pub fn cup_model() -> v1::ObjectModel {
    v1::ObjectModel {
        object_id: CUP.into(),
        geometry: Some(v1::object_model::Geometry::Mesh(v1::MeshData {
            format: v1::MeshFormat::Obj as i32,
            data: CUP_OBJ.to_vec(),
            scale: 1.0,
        })),
    }
}

/// An observation of `session` at `seq`: every joint at `q`, the cup at
/// `cup_x` metres along the base x axis.
/// The policy replica that answered a step (its `policy` timing).
pub fn policy_replica(reply: &v1::ActReply) -> String {
    reply
        .timings
        .iter()
        .find(|t| t.stage == "policy")
        .map(|t| t.replica.clone())
        .expect("a policy timing naming its replica")
}

/// One step `seq` of each of four sessions `s0`..`s3` at once, so that
/// in-flight counts differ between picks; the policy replica of each reply.
pub async fn policy_replicas_of_a_round(gateway: &GatewayClient<Channel>, seq: u64) -> Vec<String> {
    let mut calls = tokio::task::JoinSet::new();
    for s in 0..4 {
        let mut gateway = gateway.clone();
        calls.spawn(async move {
            gateway
                .act(v1::ActRequest {
                    observations: vec![observation(&format!("s{s}"), seq, 0.1, -0.1)],
                })
                .await
                .expect("a step")
                .into_inner()
        });
    }
    let mut replicas = Vec::new();
    while let Some(reply) = calls.join_next().await {
        replicas.push(policy_replica(&reply.expect("the step's task")));
    }
    replicas
}

pub fn observation(session: &str, seq: u64, q: f64, cup_x: f64) -> v1::Observation {
    let pose = Isometry3::translation(cup_x, -0.5, 0.2);
    v1::Observation {
        session_id: session.into(),
        episode_id: "episode-1".into(),
        seq,
        capture_time: Some(prost_types::Timestamp::from(std::time::SystemTime::now())),
        joint_state: Some(v1::JointState {
            position_rad: vec![q; cordvip_proto::JOINT_COUNT],
            velocity_rad_per_sec: Vec::new(),
        }),
        rgbd: Vec::new(),
        object_poses: vec![v1::ObjectPose {
            object_id: CUP.into(),
            object_in_base: Some(encode_pose(&pose)),
            ..Default::default()
        }],
        ..Default::default()
    }
}

/// A step of session `session` whose one depth frame shows the L-block
/// (`cordvip_pose_tracker::testing`) at `block_in_base`, captured at
/// `seq / 10` s, with the robot at `joints_rad`; its pose is given as well
/// when `give_pose`, so the pose tracker is asked only for a frame without.
pub fn l_block_observation(
    session: &str,
    seq: u64,
    block_in_base: &Isometry3<f64>,
    joints_rad: Vec<f64>,
    give_pose: bool,
) -> v1::Observation {
    use cordvip_pose_tracker::testing::{encode_time, l_block_frame, test_time};
    let time = test_time(seq as f64 / 10.0);
    v1::Observation {
        session_id: session.into(),
        episode_id: "episode-1".into(),
        seq,
        capture_time: Some(encode_time(time)),
        joint_state: Some(v1::JointState {
            position_rad: joints_rad,
            velocity_rad_per_sec: Vec::new(),
        }),
        rgbd: vec![l_block_frame(block_in_base, Vec::new(), time, 0.0005)],
        object_poses: if give_pose {
            vec![v1::ObjectPose {
                object_id: L_BLOCK.into(),
                object_in_base: Some(encode_pose(block_in_base)),
                ..Default::default()
            }]
        } else {
            Vec::new()
        },
        ..Default::default()
    }
}
