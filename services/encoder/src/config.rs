//! The encoder service's one config type. Every field is a flag with an
//! environment variable (`CORDVIP_ENCODER_*`) and a documented default;
//! `cordvip serve encoder --help` prints them.

use std::path::PathBuf;

use cordvip_bundle::{ExecutionProviderKind, RuntimeConfig};
use cordvip_rpc::ServerArgs;
use cordvip_telemetry::TelemetryArgs;

/// Frames one EncodeFrames call may carry; bounds the work of one call
/// (a window is 4 frames; a gateway re-encodes at most a few at a time).
pub const DEFAULT_MAX_FRAMES: usize = 64;

#[derive(Debug, Clone, clap::Args)]
pub struct EncoderConfig {
    #[command(flatten)]
    pub server: ServerArgs,
    #[command(flatten)]
    pub telemetry: TelemetryArgs,
    /// Model bundle folder (manifest.json, frame_encoder.onnx,
    /// window_fusion.onnx).
    #[arg(long, env = "CORDVIP_ENCODER_BUNDLE", value_name = "DIR")]
    pub bundle: PathBuf,
    /// ONNX Runtime library (libonnxruntime.so*). Default: ORT_DYLIB_PATH,
    /// then a project .venv's onnxruntime wheel, then next to the binary.
    #[arg(long, env = "CORDVIP_ENCODER_ORT_DYLIB", value_name = "PATH")]
    pub ort_dylib: Option<PathBuf>,
    /// Execution provider: cpu, cuda (needs onnxruntime-gpu's library) or
    /// tensorrt (TensorRT, then CUDA, then CPU per node).
    #[arg(
        long,
        env = "CORDVIP_ENCODER_EXECUTION_PROVIDER",
        default_value = "cpu"
    )]
    pub execution_provider: ExecutionProviderKind,
    /// GPU ordinal for cuda / tensorrt.
    #[arg(long, env = "CORDVIP_ENCODER_DEVICE_ID", default_value_t = 0)]
    pub device_id: i32,
    /// Threads inside one ONNX operator; 0 = one per core.
    #[arg(long, env = "CORDVIP_ENCODER_INTRA_OP_THREADS", default_value_t = 0)]
    pub intra_op_threads: usize,
    /// Let idle ONNX Runtime threads spin for work instead of sleeping:
    /// lower latency on a host where this is the only busy session, lost
    /// cores where several sessions or services share few cores.
    #[arg(long, env = "CORDVIP_ENCODER_INTRA_OP_SPINNING")]
    pub intra_op_spinning: bool,
    /// Most frames one EncodeFrames call may carry.
    #[arg(long, env = "CORDVIP_ENCODER_MAX_FRAMES", default_value_t = DEFAULT_MAX_FRAMES)]
    pub max_frames: usize,
}

impl EncoderConfig {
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
