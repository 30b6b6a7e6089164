//! Replicas of one backend: discovery by name resolution, power-of-two-
//! choices selection over in-flight calls, and retries on another replica.
//!
//! Why not `tower::balance::p2c::Balance`: a retry must go to a *different*
//! replica than the one that just failed, and `Balance` cannot exclude one,
//! so a retry could land on the failed replica again. The selection rule is
//! the same (two random replicas, the one with fewer pending calls wins, as
//! tower's `PendingRequests` load measures it).
//!
//! A replica whose call fails as a dead one's does (UNAVAILABLE, or no
//! answer before the deadline) is ejected, as Envoy's outlier detection and
//! linkerd's failure accrual do: no step goes to it until a health check
//! ([`ReplicaSet::probe_ejected`], from the discovery refresh) finds it
//! SERVING again, the checks spaced by a backoff that doubles with each
//! failure in a row. Without it every step that picks a killed replica
//! waits out the connect timeout (`--connect-timeout-ms`) before its
//! retry, until name resolution
//! drops the address. Neither tower nor tonic ejects endpoints, hence the
//! few lines here.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, RwLock};
use std::time::{Duration, Instant};

use cordvip_rpc::ClientTransport;
use rand::Rng;
use tonic::transport::Channel;

use crate::error::GatewayError;

/// How long an ejected replica waits for its first health check; each
/// further failure in a row doubles it, up to [`MAX_EJECTION`].
pub const FIRST_EJECTION: Duration = Duration::from_secs(1);
pub const MAX_EJECTION: Duration = Duration::from_secs(30);

/// One backend process.
#[derive(Debug)]
pub struct Replica {
    pub addr: SocketAddr,
    pub channel: Channel,
    in_flight: AtomicUsize,
    ejection: Mutex<Ejection>,
    /// Whether steps may go to it: set once the gateway has prepared it
    /// (registered the objects, checked the model it serves).
    admitted: AtomicBool,
}

/// Failures in a row (ejected while there are any), and when the next
/// health check is due.
#[derive(Debug, Default)]
struct Ejection {
    failures_in_a_row: u32,
    next_check: Option<Instant>,
}

impl Replica {
    fn new(addr: SocketAddr, channel: Channel) -> Self {
        Self {
            addr,
            channel,
            in_flight: AtomicUsize::new(0),
            ejection: Mutex::new(Ejection::default()),
            admitted: AtomicBool::new(false),
        }
    }

    /// Lets steps go to the replica.
    pub fn admit(&self) {
        self.admitted.store(true, Ordering::Relaxed);
    }

    pub fn is_admitted(&self) -> bool {
        self.admitted.load(Ordering::Relaxed)
    }

    fn is_ejected(&self) -> bool {
        self.ejection
            .lock()
            .map(|e| e.failures_in_a_row > 0)
            .unwrap_or(false)
    }

    fn check_due(&self, now: Instant) -> bool {
        self.ejection
            .lock()
            .map(|e| e.failures_in_a_row > 0 && e.next_check.is_none_or(|due| due <= now))
            .unwrap_or(false)
    }

    /// Takes the replica out of the balancing until it is prepared again,
    /// as a newly found one is ([`ReplicaSet::waiting`]); any ejection ends.
    pub fn withdraw(&self) {
        self.admitted.store(false, Ordering::Relaxed);
        self.answered();
    }

    /// Ends the ejection: the replica answered.
    pub fn answered(&self) {
        if let Ok(mut ejection) = self.ejection.lock() {
            *ejection = Ejection::default();
        }
    }

    /// Ejects the replica (again), its next health check a backoff away
    /// that doubles with each failure in a row; returns the backoff.
    fn failed(&self, now: Instant) -> Duration {
        let Ok(mut ejection) = self.ejection.lock() else {
            return Duration::ZERO;
        };
        let doublings = ejection.failures_in_a_row.min(16);
        ejection.failures_in_a_row = ejection.failures_in_a_row.saturating_add(1);
        let backoff = FIRST_EJECTION
            .saturating_mul(1 << doublings)
            .min(MAX_EJECTION);
        ejection.next_check = Some(now + backoff);
        backoff
    }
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
    connect_timeout: Duration,
    replicas: RwLock<BTreeMap<SocketAddr, Arc<Replica>>>,
}

impl ReplicaSet {
    pub fn new(
        stage: &'static str,
        targets: Vec<String>,
        transport: ClientTransport,
        connect_timeout: Duration,
    ) -> Self {
        Self {
            stage,
            targets,
            transport,
            connect_timeout,
            replicas: RwLock::new(BTreeMap::new()),
        }
    }

    pub fn is_configured(&self) -> bool {
        !self.targets.is_empty()
    }

    /// Resolves every target and replaces the set with what they resolve to
    /// now. A name that does not resolve (a backend not started yet) leaves
    /// no replica and is logged; the next refresh tries again. Replicas
    /// found now wait to be admitted ([`Self::waiting`]).
    pub async fn refresh(&self) {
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
        let (mut added, mut removed) = (Vec::new(), Vec::new());
        let Ok(mut replicas) = self.replicas.write() else {
            return;
        };
        replicas.retain(|addr, _| {
            let keep = resolved.iter().any(|(found, _)| found == addr);
            if !keep {
                removed.push(*addr);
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
                .connect_timeout(self.connect_timeout)
                .connect_lazy();
            replicas.insert(addr, Arc::new(Replica::new(addr, channel)));
            added.push(addr);
        }
        for addr in added {
            tracing::info!(stage = self.stage, %addr, "replica found");
        }
        for addr in removed {
            tracing::info!(stage = self.stage, %addr, "replica left");
        }
    }

    /// Health-checks every ejected replica whose check is due and returns
    /// those that answer SERVING, still ejected: the caller prepares each
    /// again before it ends the ejection, since what answers at the address
    /// may be a restarted process that has forgotten the registered objects
    /// or serves another bundle. Anything but SERVING (no answer within
    /// `timeout` included) ejects the replica for twice as long.
    pub async fn probe_ejected(&self, timeout: Duration) -> Vec<Arc<Replica>> {
        let now = Instant::now();
        let mut serving = Vec::new();
        for replica in self.all().into_iter().filter(|r| r.check_due(now)) {
            let checked = tokio::time::timeout(
                timeout,
                cordvip_rpc::health_status(replica.channel.clone(), ""),
            )
            .await;
            match checked {
                Ok(Ok(cordvip_rpc::HealthStatus::Serving)) => {
                    tracing::info!(stage = self.stage, addr = %replica.addr, "ejected replica SERVING again");
                    serving.push(replica);
                }
                other => {
                    let backoff = replica.failed(Instant::now());
                    tracing::debug!(stage = self.stage, addr = %replica.addr, ?other, next_check_ms = backoff.as_millis() as u64, "ejected replica still down");
                }
            }
        }
        serving
    }

    /// The replicas found but not admitted yet.
    pub fn waiting(&self) -> Vec<Arc<Replica>> {
        self.all()
            .into_iter()
            .filter(|r| !r.is_admitted())
            .collect()
    }

    pub fn all(&self) -> Vec<Arc<Replica>> {
        self.replicas
            .read()
            .map(|r| r.values().cloned().collect())
            .unwrap_or_default()
    }

    /// The admitted replicas.
    fn admitted(&self) -> impl Iterator<Item = Arc<Replica>> {
        self.all().into_iter().filter(|r| r.is_admitted())
    }

    /// Power of two choices among the admitted replicas not in `exclude`
    /// and not ejected; when every one left is ejected, among those (a
    /// backend whose replicas all failed once is tried rather than
    /// refused).
    pub fn pick(&self, exclude: &[SocketAddr]) -> Option<Arc<Replica>> {
        let (mut candidates, ejected): (Vec<Arc<Replica>>, Vec<Arc<Replica>>) = self
            .admitted()
            .filter(|r| !exclude.contains(&r.addr))
            .partition(|r| !r.is_ejected());
        if candidates.is_empty() {
            candidates = ejected;
        }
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
        self.admitted().max_by_key(|replica| {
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
        let result = match tokio::time::timeout(timeout, call(replica.channel.clone())).await {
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
        };
        match &result {
            Err(error) if error.withdraws_replica() => {
                tracing::warn!(stage = self.stage, addr = %replica.addr, %error, "replica withdrawn until it is admitted again");
                replica.withdraw();
            }
            Err(error) if error.ejects_replica() => {
                let backoff = replica.failed(Instant::now());
                tracing::warn!(
                    stage = self.stage,
                    addr = %replica.addr,
                    %error,
                    ejected_for_ms = backoff.as_millis() as u64,
                    "replica ejected"
                );
            }
            // Any answer, an error status included, shows the replica is up.
            _ => replica.answered(),
        }
        result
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
        let set = ReplicaSet::new(
            "test",
            Vec::new(),
            ClientTransport::plaintext(),
            Duration::from_millis(500),
        );
        {
            let mut replicas = set.replicas.write().unwrap_or_else(|e| e.into_inner());
            for &port in ports {
                let addr = SocketAddr::from(([127, 0, 0, 1], port));
                let channel =
                    tonic::transport::Endpoint::from_static("http://127.0.0.1:1").connect_lazy();
                let replica = Replica::new(addr, channel);
                replica.admit();
                replicas.insert(addr, Arc::new(replica));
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
    async fn an_ejected_replica_is_left_out_until_a_health_check_passes() {
        let set = set_of(&[1, 2]);
        let (failing, healthy) = (set.all()[0].clone(), set.all()[1].addr);
        let now = Instant::now();
        assert_eq!(failing.failed(now), FIRST_EJECTION);
        for _ in 0..50 {
            assert_eq!(set.pick(&[]).map(|r| r.addr), Some(healthy));
        }
        // Alone (the other excluded), an ejected replica is still tried.
        assert_eq!(set.pick(&[healthy]).map(|r| r.addr), Some(failing.addr));
        // Its backoff over, it is due for a check but still left out.
        assert!(!failing.check_due(now) && failing.check_due(now + FIRST_EJECTION));
        assert!(failing.is_ejected());
        // Failures in a row double the backoff up to its cap; an answer
        // ends the ejection.
        assert_eq!(failing.failed(now), 2 * FIRST_EJECTION);
        for _ in 0..10 {
            failing.failed(now);
        }
        assert_eq!(failing.failed(now), MAX_EJECTION);
        failing.answered();
        assert!(!failing.is_ejected() && !failing.check_due(now + MAX_EJECTION));
        assert_eq!(failing.failed(now), FIRST_EJECTION);
        // Withdrawn, it gets no step until admitted again, even alone.
        failing.withdraw();
        assert!(!failing.is_ejected() && set.waiting().len() == 1);
        assert_eq!(set.pick(&[healthy]).map(|r| r.addr), None);
    }

    #[tokio::test]
    async fn a_health_check_that_gets_no_answer_keeps_the_replica_ejected() {
        // Nothing listens on the replica's channel (port 1).
        let set = set_of(&[1]);
        let replica = set.all()[0].clone();
        replica.failed(Instant::now() - FIRST_EJECTION);
        assert!(
            set.probe_ejected(Duration::from_millis(500))
                .await
                .is_empty()
        );
        assert!(replica.is_ejected());
        assert!(
            !replica.check_due(Instant::now()),
            "the next check waits 2 s"
        );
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
            Duration::from_millis(500),
        );
        set.refresh().await;
        let found: Vec<SocketAddr> = set.all().iter().map(|r| r.addr).collect();
        assert!(found.len() >= 2, "{found:?}");
        // Found, but no step goes to a replica before it is admitted.
        assert_eq!(set.waiting().len(), found.len());
        assert!(set.pick(&[]).is_none() && set.pinned("s").is_none());
        set.all()[0].admit();
        assert_eq!(set.pick(&[]).map(|r| r.addr), Some(found[0]));
        set.refresh().await;
        let again: Vec<SocketAddr> = set.all().iter().map(|r| r.addr).collect();
        assert_eq!(again, found);
        assert!(set.all()[0].is_admitted(), "a refresh keeps what it had");
    }
}
