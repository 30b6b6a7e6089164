//! Policy replicas that do not answer while the gateway warms up are
//! checked when they do: one serving the gateway's model joins the
//! balancing, one serving another model never gets a step.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

use cordvip_bundle::testing::runtime_or_skip;
use cordvip_e2e::stack::{Stack, policy_replicas_of_a_round};
use cordvip_e2e::{model_flags, start_policy_on, tiny_bundle};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_late_replica_joins_only_if_it_serves_the_gateways_model() {
    let Some(runtime) = runtime_or_skip() else {
        return;
    };
    // Bound, so their addresses are known, but nothing answers on them
    // until the policies start: ModelInfo times out during warm-up.
    let bind = || async { tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap() };
    let (same_listener, other_listener) = (bind().await, bind().await);
    let same_addr = same_listener.local_addr().unwrap().to_string();
    let other_addr = other_listener.local_addr().unwrap().to_string();
    let late = format!("{same_addr},{other_addr}");
    let (stack, gateway) = Stack::with_late_policies(&runtime, &late).await;
    let first = stack.policies[0].addr.to_string();

    let bundle = tiny_bundle(&stack.spec);
    let other_bundle = stack.other_model_bundle();
    let _other = start_policy_on(
        other_listener,
        &model_flags(other_bundle.path(), &runtime, &[]),
    )
    .await;
    let _same = start_policy_on(same_listener, &model_flags(bundle.path(), &runtime, &[])).await;

    // Steps from several sessions at once, until the late replica of the
    // same model has served some (refreshes run every 0.2 s).
    let mut served = BTreeSet::new();
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut seq = 0;
    while !served.contains(&same_addr) {
        assert!(
            Instant::now() < deadline,
            "the late replica of the same model never served a step: {served:?}"
        );
        seq += 1;
        served.extend(policy_replicas_of_a_round(&gateway, seq).await);
    }
    // Time for the other replica to have been found and refused, then more
    // steps than p2c needs to reach every admitted replica.
    tokio::time::sleep(Duration::from_millis(600)).await;
    for _ in 0..8 {
        seq += 1;
        served.extend(policy_replicas_of_a_round(&gateway, seq).await);
    }
    assert!(served.contains(&first), "{served:?}");
    assert!(
        !served.contains(&other_addr),
        "a replica of another model served steps: {served:?}"
    );
}
