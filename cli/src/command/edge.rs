//! `cordvip edge`: the robot-edge agent on the drivers `--drivers` names,
//! until Ctrl-C / SIGTERM or a StopCommand from the gateway; on the
//! simulated cell, for `--episodes` episodes the cell judges.

use anyhow::Result;
use clap::Args;
use cordvip_edge::EdgeConfig;
use cordvip_edge::clock::AgentClock;
use cordvip_edge::config::DriverKind;
use cordvip_edge::drivers::kinematic::KinematicCell;

#[derive(Debug, Args)]
pub struct EdgeArgs {
    #[command(flatten)]
    pub config: EdgeConfig,
}

pub fn run(args: EdgeArgs) -> Result<()> {
    let config = args.config;
    config.validate()?;
    let drivers = match config.drivers {
        DriverKind::Sim => return run_sim_episodes(&config),
        DriverKind::Kinematic => {
            // The stand-in starts mid-range on every joint and moves at the
            // URDF velocity limits.
            let limits = cordvip_edge::load_limits(&config)?;
            KinematicCell::new(
                limits.mid_range(),
                limits.velocity_rad_per_sec,
                AgentClock::start(),
            )
            .into_drivers()
        }
        // Blocks until the hand is set up and the arm's script runs.
        DriverKind::Real => cordvip_edge::drivers::real::connect(&config)?,
    };
    // The signal handlers install on the runtime: called inside it.
    let report = super::runtime()?.block_on(async {
        cordvip_edge::run(config.clone(), drivers, cordvip_rpc::shutdown_signal()).await
    })?;
    tracing::info!(
        stop = ?report.stop,
        observations = report.session.observations_sent,
        chunks = report.session.chunks_received,
        late_steps = report.servo.steps_late,
        watchdog_holds = report.servo.watchdog_holds,
        recorded = ?report.recorded,
        "edge agent stopped"
    );
    if let Some(path) = &config.report {
        report::write(path, vec![report::episode(&report, None)])?;
    }
    Ok(())
}

/// `--drivers sim`: episodes judged by the cell, one line each.
fn run_sim_episodes(config: &EdgeConfig) -> Result<()> {
    let outcomes = super::runtime()?.block_on(async {
        cordvip_edge::episodes::run_sim_episodes(
            config,
            cordvip_rpc::shutdown_signal(),
            |outcome| println!("{}", report::verdict_line(outcome)),
        )
        .await
    })?;
    let successes = outcomes.iter().filter(|o| o.success()).count();
    println!("{successes} of {} episodes succeeded", outcomes.len());
    if let Some(path) = &config.report {
        let episodes = outcomes.iter().map(report::judged_episode).collect();
        report::write(path, episodes)?;
    }
    Ok(())
}

/// `--report`: what a run did, as JSON for scripts (`cordvip-sim eval`).
pub mod report {
    use std::path::Path;

    use anyhow::{Context, Result};
    use cordvip_edge::RunReport;
    use cordvip_edge::episodes::EpisodeOutcome;
    use cordvip_proto::v1;
    use serde_json::{Map, Value, json};

    /// `episode … (task …, seed …): success after 31 of 120 steps; 31
    /// observations, 0 past their 200 ms deadline, 0 step errors, 0 shed,
    /// 0 late action steps, 0 watchdog holds`: the verdict, then how the
    /// stack kept up.
    pub fn verdict_line(outcome: &EpisodeOutcome) -> String {
        let run = &outcome.run;
        format!(
            "episode {} (task {}, seed {}): {} after {} of {} steps; {} observations, \
             {} past their {:.0} ms deadline, {} step errors, {} shed, {} late action steps, \
             {} watchdog holds",
            run.episode_id,
            outcome.task,
            outcome.seed,
            if outcome.success() {
                "success"
            } else {
                "failure"
            },
            outcome.verdict.steps,
            outcome.verdict.max_steps,
            run.session.observations_sent,
            run.deadline_misses(),
            run.capture_period.as_secs_f64() * 1e3,
            run.session.step_errors,
            run.session.steps_shed,
            run.servo.steps_late,
            run.servo.watchdog_holds,
        )
    }

    /// An episode the simulated cell judged.
    pub fn judged_episode(outcome: &EpisodeOutcome) -> Value {
        episode(
            &outcome.run,
            Some((outcome.task.as_str(), outcome.seed, &outcome.verdict)),
        )
    }

    /// One run's record; `judged` is the cell's verdict when a simulated
    /// cell ran it.
    pub fn episode(run: &RunReport, judged: Option<(&str, u64, &v1::EvaluateReply)>) -> Value {
        let mut stage_latency_ms: Map<String, Value> = Map::new();
        for step in &run.steps {
            for (stage, ms) in &step.stages_ms {
                if let Value::Array(values) = stage_latency_ms
                    .entry(stage.clone())
                    .or_insert_with(|| Value::Array(Vec::new()))
                {
                    values.push(json!(ms));
                }
            }
        }
        let mut record = json!({
            "episode_id": run.episode_id,
            "session_id": run.session_id,
            "observations_sent": run.session.observations_sent,
            "chunks_received": run.session.chunks_received,
            "step_errors": run.session.step_errors,
            "steps_shed": run.session.steps_shed,
            "steps_late": run.servo.steps_late,
            "deadline_misses": run.deadline_misses(),
            "watchdog_holds": run.servo.watchdog_holds,
            "step_latency_ms": run.steps.iter().map(|s| s.round_trip_ms).collect::<Vec<_>>(),
            "stage_latency_ms": stage_latency_ms,
        });
        if let (Some((task, seed, verdict)), Some(fields)) = (judged, record.as_object_mut()) {
            fields.insert("task".into(), json!(task));
            fields.insert("seed".into(), json!(seed));
            fields.insert("success".into(), json!(verdict.success));
            fields.insert("steps".into(), json!(verdict.steps));
            fields.insert("max_steps".into(), json!(verdict.max_steps));
            fields.insert("measures".into(), json!(verdict.measures));
        }
        record
    }

    /// Writes `{"episodes": [...]}` to `path` through a temporary file, so
    /// a reader never sees half a report.
    pub fn write(path: &Path, episodes: Vec<Value>) -> Result<()> {
        let text = serde_json::to_string_pretty(&json!({ "episodes": episodes }))?;
        let partial = path.with_extension("json.partial");
        std::fs::write(&partial, text)
            .with_context(|| format!("--report {}: cannot write", path.display()))?;
        std::fs::rename(&partial, path)
            .with_context(|| format!("--report {}: cannot write", path.display()))
    }
}
