//! Replicas of one backend: discovery by name resolution, power-of-two-
//! choices selection over in-flight calls, and retries on another replica.
//!
//! Why not `tower::balance::p2c::Balance`: a retry must go to a *different*
//! replica than the one that just failed, and `Balance` cannot exclude one,
//! so a retry could land on the failed replica again. The selection rule is
//! the same (two random replicas, the one with fewer pending calls wins, as
//! tower's `PendingRequests` load measures it).

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, RwLock};
use std::time::Duration;

use cordvip_rpc::ClientTransport;
use rand::Rng;
use tonic::transport::Channel;

use crate::error::GatewayError;

/// One backend process.
#[derive(Debug)]
pub struct Replica {
    pub addr: SocketAddr,
    pub channel: Channel,
    in_flight: AtomicUsize,
}

/// Counts a call as pending on its replica until dropped.
struct InFlight<'a>(&'a Replica);

impl Drop for InFlight<'_> {
    fn drop(&mut self) {
        self.0.in_flight.fetch_sub(1, Ordering::Relaxed);
    }
}

/// The replicas of one stage, as last resolved.
#[derive(Debug)]
pub struct ReplicaSet {
    /// The stage name used in timings, errors and logs.
    pub stage: &'static str,
    targets: Vec<String>,
    /// Plaintext or TLS, for every replica found now or by a later refresh.
    transport: ClientTransport,
    replicas: RwLock<BTreeMap<SocketAddr, Arc<Replica>>>,
}

/// How a refresh changed the set.
#[derive(Debug, Default)]
pub struct Refresh {
    pub added: Vec<Arc<Replica>>,
    pub removed: Vec<SocketAddr>,
}

impl ReplicaSet {
    pub fn new(stage: &'static str, targets: Vec<String>, transport: ClientTransport) -> Self {
        Self {
            stage,
            targets,
            transport,
            replicas: RwLock::new(BTreeMap::new()),
        }
    }

    pub fn is_configured(&self) -> bool {
        !self.targets.is_empty()
    }

    /// Resolves every target and replaces the set with what they resolve to
    /// now. A name that does not resolve (a backend not started yet) leaves
    /// no replica and is logged; the next refresh tries again.
    pub async fn refresh(&self) -> Refresh {
        // Each address with the name it came from: a TLS replica's
        // certificate carries the name, not the address.
        let mut resolved: Vec<(SocketAddr, &str)> = Vec::new();
        for target in &self.targets {
            match tokio::net::lookup_host(target.as_str()).await {
                Ok(addrs) => resolved.extend(addrs.map(|addr| (addr, target.as_str()))),
                Err(error) => {
                    tracing::debug!(stage = self.stage, %target, %error, "backend does not resolve")
                }
            }
        }
        let mut refresh = Refresh::default();
        let Ok(mut replicas) = self.replicas.write() else {
            return refresh;
        };
        replicas.retain(|addr, _| {
            let keep = resolved.iter().any(|(found, _)| found == addr);
            if !keep {
                refresh.removed.push(*addr);
            }
            keep
        });
        for (addr, target) in resolved {
            if replicas.contains_key(&addr) {
                continue;
            }
            let endpoint = match self.transport.endpoint_at(addr, target) {
                Ok(endpoint) => endpoint,
                Err(error) => {
                    tracing::warn!(stage = self.stage, %target, %addr, %error, "cannot dial the replica");
                    continue;
                }
            };
            let channel = endpoint
                .tcp_nodelay(true)
                .connect_timeout(Duration::from_secs(2))
                .connect_lazy();
            let replica = Arc::new(Replica {
                addr,
                channel,
                in_flight: AtomicUsize::new(0),
            });
            refresh.added.push(Arc::clone(&replica));
            replicas.insert(addr, replica);
        }
        for replica in &refresh.added {
            tracing::info!(stage = self.stage, addr = %replica.addr, "replica joined");
        }
        for addr in &refresh.removed {
            tracing::info!(stage = self.stage, %addr, "replica left");
        }
        refresh
    }

    pub fn all(&self) -> Vec<Arc<Replica>> {
        self.replicas
            .read()
            .map(|r| r.values().cloned().collect())
            .unwrap_or_default()
    }

    /// Power of two choices among the replicas not in `exclude`.
    pub fn pick(&self, exclude: &[SocketAddr]) -> Option<Arc<Replica>> {
        let candidates: Vec<Arc<Replica>> = self
            .all()
            .into_iter()
            .filter(|r| !exclude.contains(&r.addr))
            .collect();
        match candidates.len() {
            0 => None,
            1 => candidates.into_iter().next(),
            n => {
                let mut rng = rand::rng();
                let a = rng.random_range(0..n);
                let b = (a + rng.random_range(1..n)) % n;
                let load = |i: usize| candidates[i].in_flight.load(Ordering::Relaxed);
                let chosen = if load(b) < load(a) { b } else { a };
                candidates.into_iter().nth(chosen)
            }
        }
    }

    /// The replica `key` (a session id) is pinned to, for stages that keep
    /// per-session state (the pose tracker's tracks): rendezvous hashing,
    /// so a replica leaving moves only its own sessions.
    pub fn pinned(&self, key: &str) -> Option<Arc<Replica>> {
        use std::hash::{Hash, Hasher};
        self.all().into_iter().max_by_key(|replica| {
            let mut hasher = std::collections::hash_map::DefaultHasher::new();
            (key, replica.addr).hash(&mut hasher);
            hasher.finish()
        })
    }

    /// Runs `call` on a replica chosen by [`Self::pick`]; a retryable
    /// failure is tried again on another replica, up to `retries` times.
    /// Returns the reply and the replica that gave it.
    pub async fn call<T, F, Fut>(
        &self,
        timeout: Duration,
        retries: u32,
        mut call: F,
    ) -> Result<(T, SocketAddr), GatewayError>
    where
        F: FnMut(Channel) -> Fut,
        Fut: std::future::Future<Output = Result<tonic::Response<T>, tonic::Status>>,
    {
        let mut tried = Vec::new();
        let mut last_error = None;
        for _ in 0..=retries {
            let Some(replica) = self.pick(&tried) else {
                break;
            };
            match self.call_on(&replica, timeout, &mut call).await {
                Ok(reply) => return Ok((reply, replica.addr)),
                Err(error) if error.is_retryable() => {
                    tracing::warn!(stage = self.stage, addr = %replica.addr, %error, "retrying on another replica");
                    tried.push(replica.addr);
                    last_error = Some(error);
                }
                Err(error) => return Err(error),
            }
        }
        Err(last_error.unwrap_or(GatewayError::NoReplica(self.stage)))
    }

    /// One call on one replica, with the deadline, counted as in flight.
    pub async fn call_on<T, F, Fut>(
        &self,
        replica: &Replica,
        timeout: Duration,
        call: &mut F,
    ) -> Result<T, GatewayError>
    where
        F: FnMut(Channel) -> Fut,
        Fut: std::future::Future<Output = Result<tonic::Response<T>, tonic::Status>>,
    {
        replica.in_flight.fetch_add(1, Ordering::Relaxed);
        let _pending = InFlight(replica);
        match tokio::time::timeout(timeout, call(replica.channel.clone())).await {
            Ok(Ok(reply)) => Ok(reply.into_inner()),
            Ok(Err(status)) => Err(GatewayError::Backend {
                stage: self.stage,
                replica: replica.addr,
                status,
            }),
            Err(_) => Err(GatewayError::BackendTimeout {
                stage: self.stage,
                replica: replica.addr,
                timeout,
            }),
        }
    }
}

/// A request carrying the deadline as grpc-timeout, so the backend can give
/// up on work nobody waits for, and the current span's trace context, so
/// the backend's server span is a child of the stage that called it.
pub fn request<T>(message: T, timeout: Duration) -> tonic::Request<T> {
    let mut request = tonic::Request::new(message);
    request.set_timeout(timeout);
    cordvip_telemetry::inject_context(&mut request);
    request
}

#[cfg(test)]
mod tests {
    use super::*;

    fn set_of(ports: &[u16]) -> ReplicaSet {
        let set = ReplicaSet::new("test", Vec::new(), ClientTransport::plaintext());
        {
            let mut replicas = set.replicas.write().unwrap_or_else(|e| e.into_inner());
            for &port in ports {
                let addr = SocketAddr::from(([127, 0, 0, 1], port));
                let channel =
                    tonic::transport::Endpoint::from_static("http://127.0.0.1:1").connect_lazy();
                replicas.insert(
                    addr,
                    Arc::new(Replica {
                        addr,
                        channel,
                        in_flight: AtomicUsize::new(0),
                    }),
                );
            }
        }
        set
    }

    #[tokio::test]
    async fn pick_prefers_the_less_loaded_of_two_and_honours_exclusions() {
        let set = set_of(&[1, 2]);
        let busy = set.all()[0].clone();
        busy.in_flight.store(5, Ordering::Relaxed);
        for _ in 0..50 {
            assert_ne!(set.pick(&[]).map(|r| r.addr), Some(busy.addr));
        }
        let idle = set.all()[1].addr;
        assert_eq!(set.pick(&[idle]).map(|r| r.addr), Some(busy.addr));
        assert!(set.pick(&[idle, busy.addr]).is_none());
    }

    #[tokio::test]
    async fn pinning_is_stable_and_moves_only_the_leaving_replicas_sessions() {
        let three = set_of(&[1, 2, 3]);
        let two = set_of(&[1, 2]);
        let sessions: Vec<String> = (0..200).map(|i| format!("session-{i}")).collect();
        let mut moved = 0;
        for s in &sessions {
            let before = three.pinned(s).map(|r| r.addr);
            assert_eq!(before, three.pinned(s).map(|r| r.addr));
            let after = two.pinned(s).map(|r| r.addr);
            if before != after {
                moved += 1;
                assert_eq!(before.map(|a| a.port()), Some(3));
            }
        }
        assert!(moved > 0, "some sessions were on the third replica");
    }

    #[tokio::test]
    async fn refresh_follows_what_names_resolve_to() {
        let set = ReplicaSet::new(
            "test",
            vec!["127.0.0.1:7".into(), "localhost:8".into()],
            ClientTransport::plaintext(),
        );
        let refresh = set.refresh().await;
        assert!(refresh.added.len() >= 2);
        let again = set.refresh().await;
        assert!(again.added.is_empty() && again.removed.is_empty());
    }
}
