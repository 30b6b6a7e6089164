//! The stage services behind the gateway, each a [`ReplicaSet`], and the
//! state every replica of a stage must share (registered object models).

use std::collections::BTreeMap;
use std::sync::RwLock;
use std::time::Duration;

use cordvip_proto::v1;
use cordvip_proto::v1::encoder_service_client::EncoderServiceClient;
use cordvip_proto::v1::point_cloud_service_client::PointCloudServiceClient;
use cordvip_proto::v1::policy_service_client::PolicyServiceClient;
use cordvip_proto::v1::pose_tracker_service_client::PoseTrackerServiceClient;
use cordvip_rpc::ClientTransport;
use tonic::transport::Channel;

use crate::config::GatewayConfig;
use crate::error::GatewayError;
use crate::replicas::{Replica, ReplicaSet, request};

pub const POINTCLOUD: &str = "pointcloud";
pub const POSE_TRACKER: &str = "pose_tracker";
pub const ENCODER: &str = "encoder";
pub const POLICY: &str = "policy";
/// A health check of an ejected replica: a live one answers at once.
const HEALTH_CHECK_TIMEOUT: Duration = Duration::from_secs(1);

pub struct Backends {
    pub pointcloud: ReplicaSet,
    pub pose_tracker: ReplicaSet,
    pub encoder: ReplicaSet,
    pub policy: ReplicaSet,
    pub call_timeout: Duration,
    pub retries: u32,
    max_message_bytes: usize,
    /// Every model registered through the gateway, so replicas that join
    /// later (or restart and forget) get them too.
    objects: RwLock<BTreeMap<String, v1::ObjectModel>>,
}

impl Backends {
    /// Every backend is dialled over `transport` (`--backend-tls-*`).
    pub fn new(config: &GatewayConfig, transport: ClientTransport) -> Self {
        let connect_timeout = Duration::from_millis(config.connect_timeout_ms);
        let set = |stage, targets: &Vec<String>| {
            ReplicaSet::new(stage, targets.clone(), transport.clone(), connect_timeout)
        };
        Self {
            pointcloud: set(POINTCLOUD, &config.pointcloud),
            pose_tracker: set(POSE_TRACKER, &config.pose_tracker),
            encoder: set(ENCODER, &config.encoder),
            policy: set(POLICY, &config.policy),
            call_timeout: Duration::from_millis(config.call_timeout_ms),
            retries: config.retries,
            max_message_bytes: config.server.max_message_bytes,
            objects: RwLock::new(BTreeMap::new()),
        }
    }

    pub fn sets(&self) -> [&ReplicaSet; 4] {
        [
            &self.pointcloud,
            &self.pose_tracker,
            &self.encoder,
            &self.policy,
        ]
    }

    pub fn pointcloud_client(
        &self,
        channel: tonic::transport::Channel,
    ) -> PointCloudServiceClient<tonic::transport::Channel> {
        PointCloudServiceClient::new(channel)
            .max_decoding_message_size(self.max_message_bytes)
            .max_encoding_message_size(self.max_message_bytes)
    }

    pub fn pose_tracker_client(
        &self,
        channel: tonic::transport::Channel,
    ) -> PoseTrackerServiceClient<tonic::transport::Channel> {
        PoseTrackerServiceClient::new(channel)
            .max_decoding_message_size(self.max_message_bytes)
            .max_encoding_message_size(self.max_message_bytes)
    }

    pub fn encoder_client(&self, channel: Channel) -> EncoderServiceClient<Channel> {
        EncoderServiceClient::new(channel)
            .max_decoding_message_size(self.max_message_bytes)
            .max_encoding_message_size(self.max_message_bytes)
    }

    pub fn policy_client(&self, channel: Channel) -> PolicyServiceClient<Channel> {
        PolicyServiceClient::new(channel)
            .max_decoding_message_size(self.max_message_bytes)
            .max_encoding_message_size(self.max_message_bytes)
    }

    /// Resolves every backend again, health-checks the ejected replicas
    /// ([`ReplicaSet::probe_ejected`]) and prepares both those found SERVING
    /// again and the replicas waiting to be admitted ([`Self::prepare`]). A
    /// replica back from ejection that cannot be prepared (a restart that
    /// serves another model) is withdrawn and waits like a new one; a
    /// waiting one that is not ready is tried again at the next refresh.
    pub async fn refresh(&self, served_model: Option<&str>) {
        for set in self.sets() {
            set.refresh().await;
            for replica in set.waiting() {
                if self.prepare(set, &replica, served_model).await {
                    replica.admit();
                }
            }
            let timeout = self.call_timeout.min(HEALTH_CHECK_TIMEOUT);
            for replica in set.probe_ejected(timeout).await {
                if self.prepare(set, &replica, served_model).await {
                    replica.answered();
                } else {
                    replica.withdraw();
                }
            }
        }
    }

    /// Whether steps may go to `replica`: a point-cloud or pose-tracker
    /// replica once it holds every registered object; an encoder or policy
    /// replica once it answers ModelInfo with `served_model` (before
    /// warm-up has agreed on one, the warm-up admits them). Says why not
    /// in the log.
    async fn prepare(
        &self,
        set: &ReplicaSet,
        replica: &Replica,
        served_model: Option<&str>,
    ) -> bool {
        let holds_objects =
            std::ptr::eq(set, &self.pointcloud) || std::ptr::eq(set, &self.pose_tracker);
        if holds_objects {
            return match self.register_all_on(set, replica).await {
                Ok(()) => true,
                Err(error) => {
                    tracing::warn!(stage = set.stage, addr = %replica.addr, %error, "cannot register objects on the replica; no steps go to it");
                    false
                }
            };
        }
        let Some(served_model) = served_model else {
            return false;
        };
        match self.model_info(set, replica).await {
            Ok(info) if info.model_id == served_model => {
                tracing::info!(stage = set.stage, addr = %replica.addr, model = %info.model_id, "replica admitted");
                true
            }
            Ok(info) => {
                tracing::warn!(stage = set.stage, addr = %replica.addr, model = %info.model_id, served_model, "replica serves another model; no steps go to it");
                false
            }
            Err(error) => {
                tracing::info!(stage = set.stage, addr = %replica.addr, %error, "replica not answering ModelInfo yet");
                false
            }
        }
    }

    /// ModelInfo of one encoder or policy replica.
    pub async fn model_info(
        &self,
        set: &ReplicaSet,
        replica: &Replica,
    ) -> Result<v1::ModelInfo, GatewayError> {
        let timeout = self.call_timeout;
        let encoder = std::ptr::eq(set, &self.encoder);
        set.call_on(replica, timeout, &mut |channel| async move {
            let ask = request(v1::ModelInfoRequest {}, timeout);
            if encoder {
                self.encoder_client(channel).model_info(ask).await
            } else {
                self.policy_client(channel).model_info(ask).await
            }
        })
        .await
    }

    /// Registers `model` on every replica of the point-cloud service and of
    /// the pose tracker, and remembers it for replicas that join later.
    pub async fn register_object(
        &self,
        model: v1::ObjectModel,
    ) -> Result<v1::RegisterObjectReply, GatewayError> {
        let mut reply = None;
        for replica in self.pointcloud.all() {
            reply = Some(self.register_on_pointcloud(&replica, &model).await?);
        }
        let Some(reply) = reply else {
            return Err(GatewayError::NoReplica(POINTCLOUD));
        };
        for replica in self.pose_tracker.all() {
            self.register_on_tracker(&replica, &model).await?;
        }
        if let Ok(mut objects) = self.objects.write() {
            objects.insert(reply.object_id.clone(), model);
        }
        Ok(reply)
    }

    async fn register_on_pointcloud(
        &self,
        replica: &Replica,
        model: &v1::ObjectModel,
    ) -> Result<v1::RegisterObjectReply, GatewayError> {
        let message = v1::RegisterObjectRequest {
            model: Some(model.clone()),
        };
        self.pointcloud
            .call_on(replica, self.call_timeout, &mut |channel| {
                let message = message.clone();
                let timeout = self.call_timeout;
                let mut client = self.pointcloud_client(channel);
                async move { client.register_object(request(message, timeout)).await }
            })
            .await
    }

    async fn register_on_tracker(
        &self,
        replica: &Replica,
        model: &v1::ObjectModel,
    ) -> Result<(), GatewayError> {
        let message = v1::RegisterTrackedObjectRequest {
            model: Some(model.clone()),
        };
        self.pose_tracker
            .call_on(replica, self.call_timeout, &mut |channel| {
                let message = message.clone();
                let timeout = self.call_timeout;
                let mut client = self.pose_tracker_client(channel);
                async move { client.register_object(request(message, timeout)).await }
            })
            .await
            .map(|_| ())
    }

    /// Registers every remembered object on one replica of `set`.
    pub async fn register_all_on(
        &self,
        set: &ReplicaSet,
        replica: &Replica,
    ) -> Result<(), GatewayError> {
        let models: Vec<v1::ObjectModel> = self
            .objects
            .read()
            .map(|o| o.values().cloned().collect())
            .unwrap_or_default();
        for model in &models {
            if std::ptr::eq(set, &self.pose_tracker) {
                self.register_on_tracker(replica, model).await?;
            } else {
                self.register_on_pointcloud(replica, model).await?;
            }
        }
        Ok(())
    }
}
