//! A policy replica that restarts at its address with another bundle gets
//! no step (its refusal of the gateway's model is retried on the other
//! replica, and every step succeeds); restarted again with the gateway's
//! model, it serves again.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeSet;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

use cordvip_bundle::testing::runtime_or_skip;
use cordvip_e2e::stack::{Stack, policy_replicas_of_a_round};
use cordvip_e2e::{model_flags, start_policy_on, tiny_bundle};

/// Rounds of four concurrent steps until `addr` has served one.
async fn until_served(
    gateway: &cordvip_proto::v1::gateway_client::GatewayClient<tonic::transport::Channel>,
    addr: &str,
    seq: &mut u64,
) {
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut served = BTreeSet::new();
    while !served.contains(addr) {
        assert!(
            Instant::now() < deadline,
            "{addr} never served a step: {served:?}"
        );
        *seq += 1;
        served.extend(policy_replicas_of_a_round(gateway, *seq).await);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_replica_restarted_with_another_model_gets_no_step() {
    let Some(runtime) = runtime_or_skip() else {
        return;
    };
    let bind = |addr: SocketAddr| async move {
        tokio::net::TcpListener::bind(addr)
            .await
            .expect("bind the replica's address")
    };
    let listener = bind("127.0.0.1:0".parse().unwrap()).await;
    let addr = listener.local_addr().unwrap();
    let restarting = addr.to_string();
    let (stack, gateway) = Stack::with_late_policies(&runtime, &restarting).await;
    let first = stack.policies[0].addr.to_string();

    let bundle = tiny_bundle(&stack.spec);
    let other_bundle = stack.other_model_bundle();
    let same_flags = model_flags(bundle.path(), &runtime, &[]);
    let other_flags = model_flags(other_bundle.path(), &runtime, &[]);

    let replica = start_policy_on(listener, &same_flags).await;
    let mut seq = 0;
    until_served(&gateway, &restarting, &mut seq).await;

    replica.stop().await.unwrap();
    let replica = start_policy_on(bind(addr).await, &other_flags).await;
    let mut served = BTreeSet::new();
    for _ in 0..20 {
        seq += 1;
        served.extend(policy_replicas_of_a_round(&gateway, seq).await);
    }
    assert_eq!(
        served,
        BTreeSet::from([first.clone()]),
        "only the replica of the gateway's model serves"
    );

    replica.stop().await.unwrap();
    let _replica = start_policy_on(bind(addr).await, &same_flags).await;
    until_served(&gateway, &restarting, &mut seq).await;
}
