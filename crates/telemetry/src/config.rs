//! The telemetry flags every service flattens into its config.

use std::net::SocketAddr;
use std::time::Duration;

/// Fraction of new traces recorded when this process starts a trace. A
/// trace begun upstream (a `traceparent` with the sampled flag) is always
/// followed, so one control step is either whole or absent.
pub const DEFAULT_TRACE_SAMPLE_RATIO: f64 = 1.0;

/// The standard OpenTelemetry variable for the OTLP endpoint, honoured
/// when neither `--otlp-endpoint` nor `CORDVIP_OTLP_ENDPOINT` is given.
pub const OTEL_ENDPOINT_ENV: &str = "OTEL_EXPORTER_OTLP_ENDPOINT";

/// Longest one OTLP export may take before it is abandoned; spans are
/// dropped rather than let a slow collector hold memory.
pub const DEFAULT_EXPORT_TIMEOUT: Duration = Duration::from_secs(5);

/// Tracing export and the metrics endpoint of one service.
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct TelemetryArgs {
    /// OTLP/gRPC collector for traces, e.g. http://localhost:4317.
    /// Default: OTEL_EXPORTER_OTLP_ENDPOINT; unset means no spans are
    /// exported.
    #[arg(long, env = "CORDVIP_OTLP_ENDPOINT", value_name = "URL")]
    pub otlp_endpoint: Option<String>,
    /// Address of the Prometheus `/metrics` endpoint: plain HTTP, also when
    /// the service serves gRPC over TLS (keep it on a private address).
    /// Default: none, no metrics server.
    #[arg(long, env = "CORDVIP_METRICS_LISTEN", value_name = "ADDR")]
    pub metrics_listen: Option<SocketAddr>,
    /// Fraction (0 to 1) of traces recorded when this service starts one;
    /// traces begun upstream follow the caller's decision.
    #[arg(
        long,
        env = "CORDVIP_TRACE_SAMPLE_RATIO",
        value_name = "RATIO",
        default_value_t = DEFAULT_TRACE_SAMPLE_RATIO,
        value_parser = parse_ratio
    )]
    pub trace_sample_ratio: f64,
}

impl Default for TelemetryArgs {
    /// Nothing exported, no metrics server.
    fn default() -> Self {
        Self {
            otlp_endpoint: None,
            metrics_listen: None,
            trace_sample_ratio: DEFAULT_TRACE_SAMPLE_RATIO,
        }
    }
}

impl TelemetryArgs {
    /// Logs only: no export even when `OTEL_EXPORTER_OTLP_ENDPOINT` is set
    /// (one-shot tools such as a health probe).
    pub fn logs_only() -> Self {
        Self {
            otlp_endpoint: Some(String::new()),
            ..Self::default()
        }
    }

    /// The collector spans go to: the flag (or `CORDVIP_OTLP_ENDPOINT`),
    /// else `OTEL_EXPORTER_OTLP_ENDPOINT`; an empty value means none.
    pub fn resolved_otlp_endpoint(&self) -> Option<String> {
        self.otlp_endpoint
            .clone()
            .or_else(|| std::env::var(OTEL_ENDPOINT_ENV).ok())
            .filter(|endpoint| !endpoint.trim().is_empty())
    }
}

fn parse_ratio(value: &str) -> Result<f64, String> {
    match value.parse::<f64>() {
        Ok(ratio) if (0.0..=1.0).contains(&ratio) => Ok(ratio),
        _ => Err(format!("expected a number from 0 to 1, got {value:?}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Flags {
        #[command(flatten)]
        telemetry: TelemetryArgs,
    }

    #[test]
    fn defaults_export_nothing_and_ratio_is_checked() {
        let flags = Flags::try_parse_from(["svc"]).unwrap();
        assert_eq!(flags.telemetry.metrics_listen, None);
        assert_eq!(
            flags.telemetry.trace_sample_ratio,
            DEFAULT_TRACE_SAMPLE_RATIO
        );
        let flags = Flags::try_parse_from([
            "svc",
            "--otlp-endpoint",
            "http://127.0.0.1:4317",
            "--metrics-listen",
            "127.0.0.1:9464",
            "--trace-sample-ratio",
            "0.25",
        ])
        .unwrap();
        assert_eq!(
            flags.telemetry.resolved_otlp_endpoint().as_deref(),
            Some("http://127.0.0.1:4317")
        );
        assert_eq!(
            flags.telemetry.metrics_listen,
            Some(SocketAddr::from(([127, 0, 0, 1], 9464)))
        );
        assert_eq!(flags.telemetry.trace_sample_ratio, 0.25);
        for bad in ["1.5", "-0.1", "half", "NaN"] {
            let flag = format!("--trace-sample-ratio={bad}");
            let error = Flags::try_parse_from(["svc", flag.as_str()]).err().unwrap();
            assert!(error.to_string().contains("from 0 to 1"), "{error}");
        }
    }
}
