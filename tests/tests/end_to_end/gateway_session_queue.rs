//! A Session stream flooded faster than its steps run: the queue behind the
//! running step keeps the newest observations, every displaced one is
//! answered with a StepError naming its seq, none goes unanswered, and the
//! last observation sent is served.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::time::Duration;

use cordvip_bundle::testing::runtime_or_skip;
use cordvip_e2e::stack::{Stack, hello, observation, open_session, to_gateway};
use cordvip_proto::v1::edge_to_gateway::Message as Up;
use cordvip_proto::v1::gateway_to_edge::Message as Down;
use tokio_stream::StreamExt;
use tonic::Code;

/// Far more than a queue of one can hold while a step runs: they are all
/// on the wire within a millisecond or so, a step through the stack takes
/// several.
const FLOOD: u64 = 40;

#[derive(Debug, PartialEq)]
enum Answer {
    Chunk,
    Superseded,
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flooded_session_serves_its_newest_observation() {
    let Some(runtime) = runtime_or_skip() else {
        return;
    };
    let stack = Stack::start(&runtime, 1, &["--session-queue", "1"]).await;
    let mut gateway = stack.client().await;
    stack.register_cup(&mut gateway).await;
    let (send, mut incoming) = open_session(&mut gateway, hello()).await;

    let mut answers = BTreeMap::new();
    let mut chunk_order = Vec::new();
    let mut next = async || {
        tokio::time::timeout(Duration::from_secs(30), incoming.next())
            .await
            .expect("the gateway answers within 30 s")
            .expect("the stream stays open")
            .expect("no stream error")
            .message
            .unwrap()
    };

    for seq in 1..=FLOOD {
        let mut obs = observation("", seq, 0.05, -0.1);
        obs.session_id.clear();
        send.send(to_gateway(Up::Observation(obs))).await.unwrap();
    }
    while (answers.len() as u64) < FLOOD {
        match next().await {
            Down::Chunk(chunk) => {
                chunk_order.push(chunk.answers_seq);
                assert_eq!(answers.insert(chunk.answers_seq, Answer::Chunk), None);
            }
            Down::Error(error) => {
                assert_eq!(error.code, Code::ResourceExhausted as i32, "{error:?}");
                assert!(error.message.contains("superseded"), "{}", error.message);
                assert_eq!(answers.insert(error.seq, Answer::Superseded), None);
            }
            Down::Accepted(_) => {}
            other => panic!("unexpected {other:?}"),
        }
    }
    assert_eq!(
        answers.keys().copied().collect::<Vec<_>>(),
        (1..=FLOOD).collect::<Vec<_>>(),
        "every observation is answered once"
    );
    assert_eq!(answers[&FLOOD], Answer::Chunk, "the newest is served");
    let superseded = answers
        .values()
        .filter(|a| **a == Answer::Superseded)
        .count();
    assert!(superseded > 0, "a flood of {FLOOD} overflowed the queue");
    assert!(
        chunk_order.is_sorted(),
        "served oldest first: {chunk_order:?}"
    );

    // The session goes on after the flood.
    let mut obs = observation("", FLOOD + 1, 0.05, -0.1);
    obs.session_id.clear();
    send.send(to_gateway(Up::Observation(obs))).await.unwrap();
    assert!(matches!(next().await, Down::Chunk(c) if c.answers_seq == FLOOD + 1));
}
