//! The policy service's one config type. Every field is a flag with an
//! environment variable (`CORDVIP_POLICY_*`) and a documented default;
//! `cordvip serve policy --help` prints them.

use std::path::PathBuf;

use cordvip_bundle::{ExecutionProviderKind, RuntimeConfig};
use cordvip_rpc::ServerArgs;
use cordvip_telemetry::TelemetryArgs;

/// Requests one denoiser batch may hold.
pub const DEFAULT_MAX_BATCH: usize = 16;
/// How long the first request of a batch waits for others. Small against
/// a 10-step DDIM loop, large against a loopback call.
pub const DEFAULT_MAX_BATCH_DELAY_MS: u64 = 2;
/// Requests waiting for the worker before new ones are refused.
pub const DEFAULT_MAX_QUEUE: usize = 64;
/// The trained process's own initial noise, N(0, 1).
pub const DEFAULT_NOISE_SCALE: f32 = 1.0;

#[derive(Debug, Clone, clap::Args)]
pub struct PolicyConfig {
    #[command(flatten)]
    pub server: ServerArgs,
    #[command(flatten)]
    pub telemetry: TelemetryArgs,
    /// Model bundle folder (manifest.json + denoiser.onnx).
    #[arg(long, env = "CORDVIP_POLICY_BUNDLE", value_name = "DIR")]
    pub bundle: PathBuf,
    /// ONNX Runtime library (libonnxruntime.so*). Default: ORT_DYLIB_PATH,
    /// then a project .venv's onnxruntime wheel, then next to the binary.
    #[arg(long, env = "CORDVIP_POLICY_ORT_DYLIB", value_name = "PATH")]
    pub ort_dylib: Option<PathBuf>,
    /// Execution provider: cpu, cuda (needs onnxruntime-gpu's library) or
    /// tensorrt (TensorRT, then CUDA, then CPU per node).
    #[arg(long, env = "CORDVIP_POLICY_EXECUTION_PROVIDER", default_value = "cpu")]
    pub execution_provider: ExecutionProviderKind,
    /// GPU ordinal for cuda / tensorrt.
    #[arg(long, env = "CORDVIP_POLICY_DEVICE_ID", default_value_t = 0)]
    pub device_id: i32,
    /// Threads inside one ONNX operator; 0 = one per core.
    #[arg(long, env = "CORDVIP_POLICY_INTRA_OP_THREADS", default_value_t = 0)]
    pub intra_op_threads: usize,
    /// Let idle ONNX Runtime threads spin for work instead of sleeping:
    /// lower latency on a host where this is the only busy session, lost
    /// cores where several sessions or services share few cores.
    #[arg(long, env = "CORDVIP_POLICY_INTRA_OP_SPINNING")]
    pub intra_op_spinning: bool,
    /// Most requests run as one batched DDIM loop; 1 turns batching off.
    #[arg(long, env = "CORDVIP_POLICY_MAX_BATCH", default_value_t = DEFAULT_MAX_BATCH,
          value_parser = at_least_one)]
    pub max_batch: usize,
    /// Longest wait, in milliseconds, for more requests to join a batch.
    #[arg(long, env = "CORDVIP_POLICY_MAX_BATCH_DELAY_MS", default_value_t = DEFAULT_MAX_BATCH_DELAY_MS)]
    pub max_batch_delay_ms: u64,
    /// Requests that may wait for the worker; more are refused with
    /// RESOURCE_EXHAUSTED.
    #[arg(long, env = "CORDVIP_POLICY_MAX_QUEUE", default_value_t = DEFAULT_MAX_QUEUE,
          value_parser = at_least_one)]
    pub max_queue: usize,
    /// DDIM steps per prediction, in place of the bundle's
    /// `scheduler.num_inference_steps` (1 to its num_train_timesteps). More
    /// steps follow the trained denoising process more closely and cost one
    /// denoiser call each. Default: the bundle's.
    #[arg(long, env = "CORDVIP_POLICY_DDIM_STEPS", value_name = "N", value_parser = at_least_one)]
    pub ddim_steps: Option<usize>,
    /// Standard deviation of the initial noise the service draws from a
    /// request's noise_seed (a request that sends its own initial_noise
    /// runs it as sent). 1 samples the distribution the policy was trained
    /// to denoise; below 1 the deterministic DDIM loop lands nearer the
    /// distribution's mode, as a lower sampling temperature does, and 0
    /// answers one condition with one chunk whatever the seed.
    #[arg(long, env = "CORDVIP_POLICY_NOISE_SCALE", value_name = "S",
          default_value_t = DEFAULT_NOISE_SCALE, value_parser = non_negative_finite)]
    pub noise_scale: f32,
}

impl PolicyConfig {
    pub fn runtime(&self) -> RuntimeConfig {
        RuntimeConfig {
            dylib: self.ort_dylib.clone(),
            execution_provider: self.execution_provider,
            device_id: self.device_id,
            intra_op_threads: self.intra_op_threads,
            intra_op_spinning: self.intra_op_spinning,
        }
    }
}

fn at_least_one(value: &str) -> Result<usize, String> {
    match value.parse::<usize>() {
        Ok(n) if n >= 1 => Ok(n),
        _ => Err(format!("expected a whole number >= 1, got {value:?}")),
    }
}

fn non_negative_finite(value: &str) -> Result<f32, String> {
    match value.parse::<f32>() {
        Ok(x) if x.is_finite() && x >= 0.0 => Ok(x),
        _ => Err(format!("expected a finite number >= 0, got {value:?}")),
    }
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    #[derive(Parser)]
    struct Flags {
        #[command(flatten)]
        config: PolicyConfig,
    }

    fn parse(extra: &[&str]) -> Result<PolicyConfig, String> {
        let argv = ["policy", "--bundle", "b"].iter().chain(extra);
        Flags::try_parse_from(argv)
            .map(|flags| flags.config)
            .map_err(|e| e.to_string())
    }

    #[test]
    fn the_noise_scale_defaults_to_the_trained_noise_and_refuses_what_is_no_scale() {
        assert_eq!(parse(&[]).unwrap().noise_scale, DEFAULT_NOISE_SCALE);
        assert_eq!(parse(&["--noise-scale", "0"]).unwrap().noise_scale, 0.0);
        for bad in ["-0.5", "nan", "inf", "half"] {
            let error = parse(&[&format!("--noise-scale={bad}")]).unwrap_err();
            assert!(error.contains("--noise-scale"), "{bad}: {error}");
            assert!(error.contains("finite number >= 0"), "{bad}: {error}");
        }
    }
}
