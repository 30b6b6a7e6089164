//! An edge agent's bidirectional Session stream: hello → accepted (with the
//! window length), each observation answered by a chunk for its seq, a
//! stream must start with its hello, and Reset starts a new episode.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Duration;

use cordvip_bundle::testing::runtime_or_skip;
use cordvip_e2e::stack::{Stack, hello, observation, open_session, to_gateway};
use cordvip_proto::v1;
use cordvip_proto::v1::edge_to_gateway::Message as Up;
use cordvip_proto::v1::gateway_to_edge::Message as Down;
use tokio_stream::StreamExt;
use tonic::Code;

async fn next(stream: &mut tonic::Streaming<v1::GatewayToEdge>) -> Result<Down, tonic::Status> {
    let message = tokio::time::timeout(Duration::from_secs(20), stream.next())
        .await
        .expect("the gateway answers within 20 s")
        .expect("the stream stays open")?;
    Ok(message.message.unwrap())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn observations_in_chunks_out() {
    let Some(runtime) = runtime_or_skip() else {
        return;
    };
    let stack = Stack::start(&runtime, 1, &[]).await;
    let mut gateway = stack.client().await;
    stack.register_cup(&mut gateway).await;

    let (send, mut incoming) = open_session(&mut gateway, hello()).await;
    match next(&mut incoming).await.unwrap() {
        Down::Accepted(accepted) => {
            assert_eq!(accepted.session_id, "edge-1");
            assert_eq!(accepted.n_obs_steps, 2);
            assert!(!accepted.model_id.is_empty());
        }
        other => panic!("expected SessionAccepted, got {other:?}"),
    }
    let mut chunks = Vec::new();
    for seq in 1..=3 {
        let mut obs = observation("", seq, 0.05 * seq as f64, -0.1);
        obs.session_id.clear(); // the stream's session is implied
        send.send(to_gateway(Up::Observation(obs))).await.unwrap();
        match next(&mut incoming).await.unwrap() {
            Down::Chunk(chunk) => {
                assert_eq!(chunk.answers_seq, seq);
                assert_eq!(chunk.session_id, "edge-1");
                chunks.push(chunk);
            }
            other => panic!("expected a chunk for seq {seq}, got {other:?}"),
        }
    }

    // A failing step is reported on the stream, which stays open.
    let mut bad = observation("edge-1", 4, 0.0, -0.1);
    bad.object_poses.clear();
    send.send(to_gateway(Up::Observation(bad))).await.unwrap();
    match next(&mut incoming).await.unwrap() {
        Down::Error(error) => {
            assert_eq!(error.seq, 4);
            assert_eq!(error.code, Code::FailedPrecondition as i32);
        }
        other => panic!("expected a StepError, got {other:?}"),
    }

    // Reset: the next observation starts a fresh window, so the same
    // inputs as seq 1 (with seq 1's noise seed under a new episode name)
    // no longer mix in older frames.
    gateway
        .reset(v1::ResetRequest {
            session_id: "edge-1".into(),
            episode_id: "episode-2".into(),
        })
        .await
        .unwrap();
    // The new episode counts its observations from 1 again, as an agent does.
    let mut fresh = observation("edge-1", 1, 0.05, -0.1);
    fresh.episode_id = "episode-2".into();
    send.send(to_gateway(Up::Observation(fresh))).await.unwrap();
    assert!(matches!(next(&mut incoming).await.unwrap(), Down::Chunk(c) if c.answers_seq == 1));
    drop(send);
    assert!(
        tokio::time::timeout(Duration::from_secs(10), incoming.next())
            .await
            .unwrap()
            .is_none(),
        "the stream ends with its client"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stream_must_start_with_its_hello() {
    let Some(runtime) = runtime_or_skip() else {
        return;
    };
    let stack = Stack::start(&runtime, 1, &[]).await;
    let mut gateway = stack.client().await;
    let (_send, mut incoming) =
        open_session(&mut gateway, Up::Observation(observation("x", 1, 0.0, 0.0))).await;
    let status = next(&mut incoming).await.unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument);
    assert!(status.message().contains("hello"), "{}", status.message());
}
