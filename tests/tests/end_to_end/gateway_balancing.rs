//! Policy replicas behind one gateway: steps spread over both, and when one
//! replica goes away the steps go on, retried on the other.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeSet;

use cordvip_bundle::testing::runtime_or_skip;
use cordvip_e2e::stack::{Stack, observation, policy_replica, policy_replicas_of_a_round};
use cordvip_proto::v1;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn steps_spread_over_replicas_and_survive_losing_one() {
    let Some(runtime) = runtime_or_skip() else {
        return;
    };
    // Rate limits off: this test fires steps as fast as the stack answers.
    let mut stack = Stack::start(
        &runtime,
        2,
        &["--call-timeout-ms", "2000", "--rate-limit-per-sec", "0"],
    )
    .await;
    let mut gateway = stack.client().await;
    stack.register_cup(&mut gateway).await;

    let mut seen = BTreeSet::new();
    for round in 0..6u64 {
        seen.extend(policy_replicas_of_a_round(&gateway, round + 1).await);
    }
    let addrs: BTreeSet<String> = stack.policies.iter().map(|p| p.addr.to_string()).collect();
    assert_eq!(seen, addrs, "both replicas served steps");

    // One replica stops; every following step still succeeds.
    let gone = stack.policies.remove(0);
    let gone_addr = gone.addr.to_string();
    gone.stop().await.unwrap();
    for seq in 10..16 {
        let reply = gateway
            .act(v1::ActRequest {
                observations: vec![observation("s0", seq, 0.1, -0.1)],
            })
            .await
            .unwrap()
            .into_inner();
        assert_ne!(policy_replica(&reply), gone_addr);
    }
}
