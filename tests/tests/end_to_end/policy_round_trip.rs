//! The policy service over a real (tiny, Rust-written) bundle: Predict runs
//! 10 DDIM steps through denoiser.onnx and unnormalizes; the numbers equal
//! a Rust reference of the same loop; a seed always gives the same actions.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use cordvip_bundle::testing::{TinySpec, reference_denoiser, runtime_or_skip};
use cordvip_e2e::{model_flags, start_policy, tiny_bundle};
use cordvip_policy::ddim::Ddim;
use cordvip_proto::convert::{Tensor, encode_f32};
use cordvip_proto::v1;
use cordvip_proto::v1::policy_service_client::PolicyServiceClient;

fn condition(dim: usize, phase: f32) -> Vec<f32> {
    (0..dim)
        .map(|i| (i as f32 * 0.3 + phase).sin() * 0.5)
        .collect()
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
    let noise: Vec<f32> = (0..spec.horizon * 22)
        .map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0)
        .collect();
    let reply = client
        .predict(v1::PredictRequest {
            initial_noise: Some(encode_f32(&[spec.horizon, 22], &noise)),
            ..predict_request(&cond, 0)
        })
        .await
        .unwrap()
        .into_inner();
    let ddim = Ddim::new(&manifest.scheduler).unwrap();
    let mut sample = noise.clone();
    for &t in ddim.timesteps() {
        let prediction = reference_denoiser(&sample, t, &cond);
        ddim.step(&prediction, t, &mut sample);
    }
    manifest.normalizer.joint_action.unnormalize(&mut sample);
    let actions = Tensor::decode("actions", reply.action_prediction.as_ref()).unwrap();
    assert_eq!(actions.shape, [spec.horizon, 22]);
    for (got, want) in actions.values.iter().zip(&sample) {
        assert!((got - want).abs() < 1e-4, "{got} vs {want}");
    }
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
