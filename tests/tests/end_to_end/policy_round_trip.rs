//! The policy service over a real (tiny, Rust-written) bundle: Predict runs
//! 10 DDIM steps through denoiser.onnx and unnormalizes; the numbers equal
//! a Rust reference of the same loop; a seed always gives the same actions;
//! `--ddim-steps` replaces the bundle's step count; `--noise-scale`
//! multiplies the noise drawn from a seed and leaves sent noise as sent.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use cordvip_bundle::Manifest;
use cordvip_bundle::testing::{TinySpec, reference_denoiser, runtime_or_skip};
use cordvip_e2e::{model_flags, start_policy, tiny_bundle};
use cordvip_policy::ddim::Ddim;
use cordvip_policy::seeded_noise;
use cordvip_proto::convert::{Tensor, encode_f32};
use cordvip_proto::v1;
use cordvip_proto::v1::policy_service_client::PolicyServiceClient;
use tonic::transport::Channel;

fn condition(dim: usize, phase: f32) -> Vec<f32> {
    (0..dim)
        .map(|i| (i as f32 * 0.3 + phase).sin() * 0.5)
        .collect()
}

fn fixed_noise(len: usize) -> Vec<f32> {
    (0..len)
        .map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0)
        .collect()
}

/// The DDIM loop of `manifest`'s scheduler over the reference denoiser,
/// unnormalized: what the service must answer for this noise and condition.
fn reference_actions(manifest: &Manifest, noise: &[f32], condition: &[f32]) -> Vec<f32> {
    let ddim = Ddim::new(&manifest.scheduler).unwrap();
    let mut sample = noise.to_vec();
    for &t in ddim.timesteps() {
        let prediction = reference_denoiser(&sample, t, condition);
        ddim.step(&prediction, t, &mut sample);
    }
    manifest.normalizer.joint_action.unnormalize(&mut sample);
    sample
}

fn assert_close(got: &[f32], want: &[f32]) {
    assert_eq!(got.len(), want.len());
    for (got, want) in got.iter().zip(want) {
        assert!((got - want).abs() < 1e-4, "{got} vs {want}");
    }
}

/// Predict from the given initial noise (`horizon x 22`): the reply and
/// its decoded actions.
async fn predict_from(
    client: &mut PolicyServiceClient<Channel>,
    condition: &[f32],
    noise: &[f32],
    horizon: usize,
) -> (v1::PredictReply, Tensor) {
    let reply = client
        .predict(v1::PredictRequest {
            initial_noise: Some(encode_f32(&[horizon, 22], noise)),
            ..predict_request(condition, 0)
        })
        .await
        .unwrap()
        .into_inner();
    let actions = Tensor::decode("actions", reply.action_prediction.as_ref()).unwrap();
    (reply, actions)
}

fn predict_request(condition: &[f32], seed: u64) -> v1::PredictRequest {
    v1::PredictRequest {
        condition: Some(encode_f32(&[condition.len()], condition)),
        noise_seed: seed,
        initial_noise: None,
        session_id: "test".into(),
        seq: 0,
        ..Default::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn predict_runs_the_ddim_loop_and_unnormalizes() {
    let Some(runtime) = runtime_or_skip() else {
        return;
    };
    let spec = TinySpec::default();
    let bundle = tiny_bundle(&spec);
    let manifest = spec.manifest();
    let server = start_policy(&model_flags(bundle.path(), &runtime, &[])).await;
    let mut client = PolicyServiceClient::new(server.channel().await);

    let info = client
        .model_info(v1::ModelInfoRequest {})
        .await
        .unwrap()
        .into_inner();
    assert_eq!(info, manifest.model_info());
    assert_eq!(info.ddim_steps, 10);

    // Given initial noise: compare with the loop computed here.
    let cond = condition(spec.condition_dim(), 0.0);
    let noise = fixed_noise(spec.horizon * 22);
    let (reply, actions) = predict_from(&mut client, &cond, &noise, spec.horizon).await;
    assert_eq!(actions.shape, [spec.horizon, 22]);
    assert_close(
        &actions.values,
        &reference_actions(&manifest, &noise, &cond),
    );
    assert_eq!(reply.execute_from, 1);
    assert_eq!(reply.execute_count, 4);
    assert_eq!(reply.batch_size, 1);
    let stages: Vec<&str> = reply.timings.iter().map(|t| t.stage.as_str()).collect();
    assert_eq!(stages, ["policy_queue", "policy"]);

    // Clipped x0 in [-1, 1] unnormalizes into the action range.
    let action = &manifest.normalizer.joint_action;
    for row in actions.values.chunks_exact(22) {
        for (j, v) in row.iter().enumerate() {
            let (lo, hi) = (
                (-1.0 - action.offset[j]) / action.scale[j],
                (1.0 - action.offset[j]) / action.scale[j],
            );
            assert!(
                *v >= lo - 1e-4 && *v <= hi + 1e-4,
                "joint {j}: {v} outside [{lo}, {hi}]"
            );
        }
    }

    // Seeds: the same seed gives the same actions, another seed others.
    let a = client
        .predict(predict_request(&cond, 42))
        .await
        .unwrap()
        .into_inner();
    let b = client
        .predict(predict_request(&cond, 42))
        .await
        .unwrap()
        .into_inner();
    let c = client
        .predict(predict_request(&cond, 43))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(a.action_prediction, b.action_prediction);
    assert_ne!(a.action_prediction, c.action_prediction);
    server.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ddim_steps_flag_replaces_the_bundles_step_count() {
    let Some(runtime) = runtime_or_skip() else {
        return;
    };
    let spec = TinySpec::default();
    let bundle = tiny_bundle(&spec);
    let flags = model_flags(bundle.path(), &runtime, &["--ddim-steps", "20"]);
    let server = start_policy(&flags).await;
    let mut client = PolicyServiceClient::new(server.channel().await);

    let info = client
        .model_info(v1::ModelInfoRequest {})
        .await
        .unwrap()
        .into_inner();
    assert_eq!(info.ddim_steps, 20);

    let cond = condition(spec.condition_dim(), 0.3);
    let noise = fixed_noise(spec.horizon * 22);
    let (_, actions) = predict_from(&mut client, &cond, &noise, spec.horizon).await;
    let mut twenty_steps = spec.manifest();
    twenty_steps.scheduler.num_inference_steps = 20;
    let want = reference_actions(&twenty_steps, &noise, &cond);
    assert_close(&actions.values, &want);
    // The bundle's own 10 steps give other actions: the flag took effect.
    let ten_steps = reference_actions(&spec.manifest(), &noise, &cond);
    assert!(
        want.iter()
            .zip(&ten_steps)
            .any(|(a, b)| (a - b).abs() > 1e-3),
        "20 and 10 DDIM steps gave the same actions"
    );
    server.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn noise_scale_multiplies_the_noise_drawn_from_a_seed() {
    let Some(runtime) = runtime_or_skip() else {
        return;
    };
    let spec = TinySpec::default();
    let manifest = spec.manifest();
    let bundle = tiny_bundle(&spec);
    let cond = condition(spec.condition_dim(), 0.6);
    let len = spec.horizon * 22;
    let actions_of = |reply: v1::PredictReply| {
        Tensor::decode("actions", reply.action_prediction.as_ref())
            .unwrap()
            .values
    };

    let half = start_policy(&model_flags(
        bundle.path(),
        &runtime,
        &["--noise-scale", "0.5"],
    ))
    .await;
    let mut client = PolicyServiceClient::new(half.channel().await);
    let seeded = client.predict(predict_request(&cond, 42)).await.unwrap();
    let halved: Vec<f32> = seeded_noise(42, len).iter().map(|x| x * 0.5).collect();
    assert_close(
        &actions_of(seeded.into_inner()),
        &reference_actions(&manifest, &halved, &cond),
    );
    // Noise the caller sends is its own choice: run as sent, not scaled.
    let noise = fixed_noise(len);
    let (_, sent) = predict_from(&mut client, &cond, &noise, spec.horizon).await;
    assert_close(&sent.values, &reference_actions(&manifest, &noise, &cond));
    half.stop().await.unwrap();

    let zero = start_policy(&model_flags(
        bundle.path(),
        &runtime,
        &["--noise-scale", "0"],
    ))
    .await;
    let mut client = PolicyServiceClient::new(zero.channel().await);
    let a = client.predict(predict_request(&cond, 42)).await.unwrap();
    let b = client.predict(predict_request(&cond, 43)).await.unwrap();
    let (a, b) = (actions_of(a.into_inner()), actions_of(b.into_inner()));
    assert_eq!(a, b, "at scale 0 the seed must not matter");
    assert_close(&a, &reference_actions(&manifest, &vec![0.0; len], &cond));
    zero.stop().await.unwrap();
}
