//! Inference benchmark: the encoder and policy services over loopback gRPC
//! beside PyTorch eager on the same checkpoint.
//!
//! ```text
//! cargo bench -p cordvip-e2e --bench inference -- [--preset small|paper] [--quick]
//! ```
//!
//! One inference is what one control step needs: encode the newest frame
//! (the other n_obs_steps - 1 frames' features are reused, as the gateway
//! does), fuse the window, run the DDIM loop. The "uncached" row encodes the
//! whole window every time, as the authors' code and the PyTorch row do.
//! Throughput runs N concurrent sessions against one replica, with the
//! policy's cross-session batching on (--max-batch 16) and off (1).
//!
//! The bundle is exported from a one-step training run on synthetic data in
//! target/bench/<preset>: timing does not depend on the weights' values.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use cordvip_bundle::testing::runtime_or_skip;
use cordvip_e2e::bench::{bench_bundle, percentile, repository_root};
use cordvip_e2e::{model_flags, start_encoder, start_policy};
use cordvip_proto::convert::encode_f32;
use cordvip_proto::v1;
use cordvip_proto::v1::encoder_service_client::EncoderServiceClient;
use cordvip_proto::v1::policy_service_client::PolicyServiceClient;
use tonic::transport::Channel;

struct Options {
    preset: String,
    quick: bool,
}

fn options() -> Options {
    let mut options = Options {
        preset: "small".to_owned(),
        quick: false,
    };
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        match arg.as_str() {
            "--preset" => options.preset = args.next().expect("--preset needs a value"),
            "--quick" => options.quick = true,
            // cargo bench passes --bench to every harness.
            "--bench" => {}
            other => panic!("unknown argument {other}; use --preset small|paper, --quick"),
        }
    }
    options
}

/// The PyTorch peer's figures (JSON from `cordvip-train bench`).
fn pytorch_eager(root: &Path, checkpoint: &Path, runs: usize) -> serde_json::Value {
    let output = Command::new(root.join(".venv/bin/cordvip-train"))
        .args(["bench", "--checkpoint"])
        .arg(checkpoint)
        .args(["--runs", &runs.to_string(), "--threads", "2"])
        .output()
        .expect("run cordvip-train bench");
    assert!(
        output.status.success(),
        "cordvip-train bench failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).expect("cordvip-train bench prints JSON")
}

/// Deterministic clouds in a plausible workspace range, N x 3 metres.
fn cloud(points: usize, phase: f32) -> Vec<f32> {
    (0..points * 3)
        .map(|i| 0.4 + 0.1 * (i as f32 * 0.37 + phase).sin())
        .collect()
}

#[derive(Clone)]
struct Step {
    encoder: EncoderServiceClient<Channel>,
    policy: PolicyServiceClient<Channel>,
    info: v1::ModelInfo,
}

impl Step {
    fn frame(&self, phase: f32) -> v1::EncoderFrame {
        let (hand, object) = (
            self.info.hand_points as usize,
            self.info.object_points as usize,
        );
        v1::EncoderFrame {
            hand_points: Some(encode_f32(&[hand, 3], &cloud(hand, phase))),
            object_points: Some(encode_f32(&[object, 3], &cloud(object, phase + 1.0))),
            ..Default::default()
        }
    }

    /// One control step; `cached` holds the window's older features.
    /// Returns the policy's batch size.
    async fn run(&mut self, cached: &mut Vec<v1::FrameFeatures>, new_frames: usize) -> u32 {
        let n_obs = self.info.n_obs_steps as usize;
        let frames = (0..new_frames).map(|i| self.frame(i as f32)).collect();
        let encoded = self
            .encoder
            .encode_frames(v1::EncodeFramesRequest {
                frames,
                ..Default::default()
            })
            .await
            .unwrap()
            .into_inner()
            .frames;
        cached.extend(encoded);
        let excess = cached.len().saturating_sub(n_obs);
        cached.drain(..excess);
        while cached.len() < n_obs {
            // Episode start: the authors repeat the first frame.
            cached.insert(0, cached[0].clone());
        }
        let joints = vec![0.1_f32; n_obs * cordvip_proto::JOINT_COUNT];
        let condition = self
            .encoder
            .fuse_window(v1::FuseWindowRequest {
                window: cached.clone(),
                joint_states: Some(encode_f32(&[n_obs, cordvip_proto::JOINT_COUNT], &joints)),
                with_contact_map: false,
                ..Default::default()
            })
            .await
            .unwrap()
            .into_inner()
            .condition;
        self.policy
            .predict(v1::PredictRequest {
                condition,
                noise_seed: 7,
                ..Default::default()
            })
            .await
            .unwrap()
            .into_inner()
            .batch_size
    }
}

/// Two intra-op threads (the machine's two cores, as torch gets) instead of
/// the test fixtures' one.
fn two_threads(mut flags: Vec<String>) -> Vec<String> {
    if let Some(i) = flags.iter().position(|f| f == "--intra-op-threads") {
        flags[i + 1] = "2".to_owned();
    }
    flags
}

/// Sequential latency, milliseconds, sorted.
async fn latency(step: &Step, runs: usize, new_frames: usize) -> Vec<f64> {
    let mut step = step.clone();
    let mut cached = Vec::new();
    step.run(&mut cached, new_frames).await;
    let mut millis = Vec::with_capacity(runs);
    for _ in 0..runs {
        let started = Instant::now();
        step.run(&mut cached, new_frames).await;
        millis.push(started.elapsed().as_secs_f64() * 1e3);
    }
    millis.sort_by(f64::total_cmp);
    millis
}

/// `sessions` concurrent control loops for `duration`; returns
/// (inferences per second, mean policy batch, p50 ms, p99 ms).
async fn throughput(step: &Step, sessions: usize, duration: Duration) -> (f64, f64, f64, f64) {
    let started = Instant::now();
    let tasks: Vec<_> = (0..sessions)
        .map(|_| {
            let mut step = step.clone();
            tokio::spawn(async move {
                let mut cached = Vec::new();
                step.run(&mut cached, 1).await;
                let mut samples = Vec::new();
                while started.elapsed() < duration {
                    let t = Instant::now();
                    let batch = step.run(&mut cached, 1).await;
                    samples.push((t.elapsed().as_secs_f64() * 1e3, batch));
                }
                samples
            })
        })
        .collect();
    let mut samples = Vec::new();
    for task in tasks {
        samples.extend(task.await.unwrap());
    }
    let wall = started.elapsed().as_secs_f64();
    let mut millis: Vec<f64> = samples.iter().map(|s| s.0).collect();
    millis.sort_by(f64::total_cmp);
    let mean_batch =
        samples.iter().map(|s| f64::from(s.1)).sum::<f64>() / samples.len().max(1) as f64;
    (
        samples.len() as f64 / wall,
        mean_batch,
        percentile(&millis, 0.5),
        percentile(&millis, 0.99),
    )
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    let options = options();
    let root = repository_root();
    let Some(runtime) = runtime_or_skip() else {
        return;
    };
    let (bundle, checkpoint) = bench_bundle(&options.preset, &root);
    let (runs, duration) = if options.quick {
        (5, Duration::from_secs(3))
    } else if options.preset == "paper" {
        (10, Duration::from_secs(20))
    } else {
        (50, Duration::from_secs(10))
    };
    let encoder = start_encoder(&two_threads(model_flags(&bundle, &runtime, &[]))).await;
    let encoder_client = EncoderServiceClient::new(encoder.channel().await);

    println!(
        "inference benchmark, preset {}, bundle {}",
        options.preset,
        bundle.display()
    );
    let mut rows = Vec::new();
    for (label, max_batch) in [("on", "16"), ("off", "1")] {
        let flags = model_flags(&bundle, &runtime, &["--max-batch", max_batch]);
        let policy = start_policy(&two_threads(flags)).await;
        let mut policy_client = PolicyServiceClient::new(policy.channel().await);
        let info = policy_client
            .model_info(v1::ModelInfoRequest {})
            .await
            .unwrap()
            .into_inner();
        let step = Step {
            encoder: encoder_client.clone(),
            policy: policy_client,
            info: info.clone(),
        };
        if label == "on" {
            let cached = latency(&step, runs, 1).await;
            let uncached = latency(&step, runs, info.n_obs_steps as usize).await;
            let torch = pytorch_eager(&root, &checkpoint, runs);
            let torch_ms = torch["median_ms"].as_f64().unwrap();
            println!(
                "model {} ({} U-Net parameters), {} DDIM steps, n_obs_steps {}, {}+{} points",
                info.model_id,
                torch["unet_parameters"],
                info.ddim_steps,
                info.n_obs_steps,
                info.hand_points,
                info.object_points
            );
            println!("\nbatch 1, one session, {runs} runs (median / p90 ms):");
            println!(
                "  {:<44} {:>8.1} {:>8.1}",
                torch["runtime"].as_str().unwrap_or("pytorch eager"),
                torch_ms,
                torch["p90_ms"].as_f64().unwrap()
            );
            for (name, millis) in [
                ("rust services, new frame encoded (gateway)", &cached),
                ("rust services, whole window encoded", &uncached),
            ] {
                let median = percentile(millis, 0.5);
                println!(
                    "  {:<44} {:>8.1} {:>8.1}   {:.2}x pytorch",
                    name,
                    median,
                    percentile(millis, 0.9),
                    torch_ms / median
                );
            }
            println!("\nthroughput, one replica, {duration:?} per row:");
            println!(
                "  {:<9} {:>8} {:>12} {:>10} {:>8} {:>8}",
                "batching", "sessions", "inference/s", "mean batch", "p50 ms", "p99 ms"
            );
        }
        for sessions in [1, 4, 16] {
            let (rate, batch, p50, p99) = throughput(&step, sessions, duration).await;
            rows.push((label, sessions, rate));
            println!("  {label:<9} {sessions:>8} {rate:>12.1} {batch:>10.2} {p50:>8.1} {p99:>8.1}");
        }
        policy.stop().await.unwrap();
    }
    for sessions in [4, 16] {
        let rate = |label| {
            rows.iter()
                .find(|r| r.0 == label && r.1 == sessions)
                .map_or(f64::NAN, |r| r.2)
        };
        println!(
            "batching gain at {sessions} sessions: {:.2}x",
            rate("on") / rate("off")
        );
    }
    encoder.stop().await.unwrap();
}
