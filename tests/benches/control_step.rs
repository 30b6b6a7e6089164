//! Control-step latency through the whole served stack on loopback:
//! point-cloud, encoder, policy replicas and the gateway in one process,
//! over an exported bundle (the `small` bench bundle by default).
//!
//! ```text
//! cargo bench -p cordvip-e2e --bench control_step -- [--quick] [--bundle DIR]
//! ```
//!
//! Steps are unary `Act` calls carrying one observation of a named session
//! (appended to the session's window by the gateway, as the edge's Session
//! stream does), the cup's pose given so no tracker runs. Batch 1 is one
//! session calling back to back; "sustained" is K sessions on their own
//! connections, each sending a step every 200 ms (the control period).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;
use std::time::{Duration, Instant};

use cordvip_bundle::Manifest;
use cordvip_bundle::testing::runtime_or_skip;
use cordvip_e2e::bench::{bench_bundle, percentile, repository_root};
use cordvip_e2e::stack::{CUP, Stack, observation};
use cordvip_proto::v1;
use cordvip_proto::v1::gateway_client::GatewayClient;
use tonic::transport::Channel;

const CONTROL_PERIOD: Duration = Duration::from_millis(200);

struct Options {
    quick: bool,
    bundle: Option<PathBuf>,
}

fn options() -> Options {
    let mut options = Options {
        quick: false,
        bundle: None,
    };
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        match arg.as_str() {
            "--quick" => options.quick = true,
            "--bundle" => {
                options.bundle = Some(args.next().expect("--bundle needs a folder").into());
            }
            // cargo bench passes --bench to every harness.
            "--bench" => {}
            other => panic!("unknown argument {other}; use --quick, --bundle DIR"),
        }
    }
    options
}

fn sorted(mut values: Vec<f64>) -> Vec<f64> {
    values.sort_by(f64::total_cmp);
    values
}

fn millis(duration: Duration) -> f64 {
    duration.as_secs_f64() * 1e3
}

/// The stack with `replicas` policy replicas. The gateway's per-client rate
/// limit is off (every bench session is the same unauthenticated client, and
/// the limit is not what is measured); the cup gets `object_points`, the
/// manifest's.
async fn start_stack(
    runtime: &cordvip_bundle::RuntimeConfig,
    bundle: &std::path::Path,
    object_points: usize,
    replicas: usize,
) -> Stack<Manifest> {
    let object_points = format!("{CUP}={object_points}");
    let stack = Stack::start_on_bundle(
        runtime,
        bundle,
        replicas,
        &[
            "--rate-limit-per-sec",
            "0",
            "--object-points",
            &object_points,
        ],
    )
    .await;
    stack.register_cup(&mut stack.client().await).await;
    stack
}

/// One control session of the bench: its own connection and sequence.
struct Session {
    client: GatewayClient<Channel>,
    id: String,
    seq: u64,
}

impl Session {
    async fn open<M>(stack: &Stack<M>, id: String) -> Self {
        Self {
            client: stack.client().await,
            id,
            seq: 0,
        }
    }

    /// One step; returns the client round trip and the reply's timings.
    async fn step(&mut self) -> (Duration, Vec<v1::StageTiming>) {
        self.seq += 1;
        // The joints move a little every step so no stage sees a repeat.
        let q = 0.1 + 0.002 * (self.seq % 50) as f64;
        let request = v1::ActRequest {
            observations: vec![observation(&self.id, self.seq, q, 0.5)],
        };
        let started = Instant::now();
        let reply = self.client.act(request).await.unwrap().into_inner();
        (started.elapsed(), reply.timings)
    }
}

fn stage_ms(timing: &v1::StageTiming) -> f64 {
    let duration = timing.duration.unwrap_or_default();
    duration.seconds as f64 * 1e3 + f64::from(duration.nanos) * 1e-6
}

/// The figures of one batch-1 step, milliseconds.
struct StepMs {
    round_trip: f64,
    /// Each stage the gateway timed around its backend call (including
    /// that call's transport), in pipeline order.
    stages: Vec<(String, f64)>,
    /// The gateway's "total": from the step's start in the gateway (after
    /// admission and request decoding) to its reply being built.
    gateway_total: f64,
    /// What the policy replica reported of its own work (batch queue +
    /// denoising), inside the gateway's "policy" stage.
    policy_own: f64,
}

impl StepMs {
    fn new(round_trip: Duration, timings: &[v1::StageTiming]) -> Self {
        let mut stages: Vec<(String, f64)> = Vec::new();
        let mut gateway_total = f64::NAN;
        let mut policy_own = 0.0;
        for timing in timings {
            let ms = stage_ms(timing);
            match timing.stage.as_str() {
                "total" => gateway_total = ms,
                // Backend-reported parts of a stage, already inside it.
                nested if nested.starts_with("policy.") => policy_own += ms,
                stage => match stages.iter_mut().find(|(name, _)| name == stage) {
                    Some((_, total)) => *total += ms,
                    None => stages.push((stage.to_owned(), ms)),
                },
            }
        }
        Self {
            round_trip: millis(round_trip),
            stages,
            gateway_total,
            policy_own,
        }
    }

    fn stage(&self, name: &str) -> f64 {
        self.stages
            .iter()
            .find(|(stage, _)| stage == name)
            .map_or(0.0, |(_, ms)| *ms)
    }

    fn backend_stages(&self) -> f64 {
        self.stages.iter().map(|(_, ms)| ms).sum()
    }

    /// Client round trip minus the gateway's backend stages: client ↔
    /// gateway transport and the gateway's own work.
    fn overhead(&self) -> f64 {
        self.round_trip - self.backend_stages()
    }
}

async fn batch_one(stack: &Stack<Manifest>, warm_up: usize, steps: usize) {
    let mut session = Session::open(stack, "bench-batch-1".to_owned()).await;
    for _ in 0..warm_up {
        session.step().await;
    }
    let mut samples = Vec::with_capacity(steps);
    for _ in 0..steps {
        let (round_trip, timings) = session.step().await;
        samples.push(StepMs::new(round_trip, &timings));
    }
    let column = |f: &dyn Fn(&StepMs) -> f64| sorted(samples.iter().map(f).collect());
    let mean_round_trip = samples.iter().map(|s| s.round_trip).sum::<f64>() / steps as f64;
    let row = |name: &str, values: &[f64]| {
        let mean = values.iter().sum::<f64>() / values.len() as f64;
        println!(
            "  {:<44} {:>8.2} {:>8.2} {:>8.2} {:>6.1} %",
            name,
            percentile(values, 0.5),
            percentile(values, 0.99),
            mean,
            100.0 * mean / mean_round_trip
        );
    };
    println!("\nbatch 1: one session, sequential Act calls, {steps} steps after {warm_up} warm-up");
    println!(
        "  {:<44} {:>8} {:>8} {:>8} {:>8}",
        "", "p50 ms", "p99 ms", "mean ms", "share"
    );
    row("client round trip", &column(&|s| s.round_trip));
    let names: Vec<String> = samples[0]
        .stages
        .iter()
        .map(|(name, _)| name.clone())
        .collect();
    for name in &names {
        row(
            &format!("stage {name} (incl. its transport)"),
            &column(&|s| s.stage(name)),
        );
    }
    row(
        "  of which policy's own (queue + denoise)",
        &column(&|s| s.policy_own),
    );
    row(
        "  of which policy transport (stage - own)",
        &column(&|s| s.stage("policy") - s.policy_own),
    );
    row("gateway \"total\"", &column(&|s| s.gateway_total));
    row(
        "gateway outside stages (total - stages)",
        &column(&|s| s.gateway_total - s.backend_stages()),
    );
    row(
        "client <-> gateway transport (rtt - total)",
        &column(&|s| s.round_trip - s.gateway_total),
    );
    let overhead = column(&StepMs::overhead);
    row("transport + gateway overhead (rtt - stages)", &overhead);
    let p99 = percentile(&overhead, 0.99);
    println!(
        "  overhead target < 2 ms per step: p50 {:.2} ms, p99 {:.2} ms -> {}",
        percentile(&overhead, 0.5),
        p99,
        if p99 < 2.0 { "met" } else { "MISSED at p99" }
    );
}

/// One sustained row's figures.
struct Sustained {
    steps: usize,
    scheduled: usize,
    p50_ms: f64,
    p99_ms: f64,
}

impl Sustained {
    /// More than 1 % of the scheduled steps skipped: the share of steps
    /// a p99 under the period allows to overrun it.
    fn fell_behind(&self) -> bool {
        self.steps * 100 < self.scheduled * 99
    }

    fn within_period(&self) -> bool {
        self.p99_ms < millis(CONTROL_PERIOD) && !self.fell_behind()
    }
}

/// `sessions` sessions each stepping every control period for `duration`.
/// A step still running when its next tick comes makes that tick skipped,
/// so a session that cannot keep up runs fewer steps than scheduled.
async fn sustained(
    stack: &Stack<Manifest>,
    round: usize,
    sessions: usize,
    duration: Duration,
) -> Sustained {
    let mut opened = Vec::with_capacity(sessions);
    for k in 0..sessions {
        let mut session = Session::open(stack, format!("bench-{round}-{k}")).await;
        // The first step starts the episode (window padding); not timed.
        session.step().await;
        opened.push(session);
    }
    let started = Instant::now();
    let tasks: Vec<_> = opened
        .into_iter()
        .map(|mut session| {
            tokio::spawn(async move {
                let mut ticks = tokio::time::interval(CONTROL_PERIOD);
                ticks.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
                let mut round_trips_ms = Vec::new();
                loop {
                    ticks.tick().await;
                    if started.elapsed() >= duration {
                        break;
                    }
                    round_trips_ms.push(millis(session.step().await.0));
                }
                round_trips_ms
            })
        })
        .collect();
    let mut round_trips_ms = Vec::new();
    for task in tasks {
        round_trips_ms.extend(task.await.unwrap());
    }
    let round_trips_ms = sorted(round_trips_ms);
    let per_session = duration.as_millis().div_ceil(CONTROL_PERIOD.as_millis()) as usize;
    Sustained {
        steps: round_trips_ms.len(),
        scheduled: per_session * sessions,
        p50_ms: percentile(&round_trips_ms, 0.5),
        p99_ms: percentile(&round_trips_ms, 0.99),
    }
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    let options = options();
    let Some(runtime) = runtime_or_skip() else {
        return;
    };
    let bundle = options
        .bundle
        .unwrap_or_else(|| bench_bundle("small", &repository_root()).0);
    let (warm_up, steps, duration) = if options.quick {
        (5, 30, Duration::from_secs(4))
    } else {
        (10, 200, Duration::from_secs(10))
    };
    let manifest = Manifest::read_dir(&bundle).expect("read the bundle's manifest");
    println!(
        "control-step benchmark, bundle {} (model {}, {} + {} points, n_obs_steps {})",
        bundle.display(),
        manifest.model_id,
        manifest.observation.hand_points,
        manifest.observation.object_points,
        manifest.observation.n_obs_steps
    );
    println!(
        "stack in one process on loopback: point-cloud, encoder, policy replica(s), gateway; \
         one intra-op thread per model service; {} CPU cores",
        std::thread::available_parallelism().map_or(0, std::num::NonZero::get)
    );

    let mut largest = Vec::new();
    for replicas in [1, 3] {
        let stack = start_stack(
            &runtime,
            &bundle,
            manifest.observation.object_points,
            replicas,
        )
        .await;
        if replicas == 1 {
            batch_one(&stack, warm_up, steps).await;
        }
        println!(
            "\nsustained at 5 Hz, {replicas} policy replica(s), {duration:?} per row \
             (all replicas share the same cores):"
        );
        println!(
            "  {:>8} {:>7} {:>10} {:>8} {:>8}  within 200 ms",
            "sessions", "steps", "scheduled", "p50 ms", "p99 ms"
        );
        let mut best = 0;
        let mut sessions = 1;
        loop {
            let row = sustained(&stack, replicas * 100 + sessions, sessions, duration).await;
            let verdict = if row.within_period() {
                "yes"
            } else if row.fell_behind() {
                "no (fell behind)"
            } else {
                "no (p99)"
            };
            println!(
                "  {:>8} {:>7} {:>10} {:>8.1} {:>8.1}  {verdict}",
                sessions, row.steps, row.scheduled, row.p50_ms, row.p99_ms
            );
            if !row.within_period() {
                break;
            }
            best = sessions;
            sessions *= 2;
        }
        largest.push((replicas, best));
    }
    println!();
    for (replicas, best) in largest {
        println!("largest sessions at 5 Hz with p99 < 200 ms, {replicas} replica(s): {best}");
    }
    println!("\nreference (from the issue, not run here):");
    println!("  LeRobot asynchronous inference: < 100 ms round trip on a LAN");
    println!("  openpi: ~86 ms per inference for its model on an RTX 4090");
}
