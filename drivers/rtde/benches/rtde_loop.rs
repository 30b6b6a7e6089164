//! A 500 Hz servo loop against the fake e-Series controller: the loop
//! waits for each data package, then sends the next servoj target, as an
//! edge control loop does.
//!
//! Figures: the achieved loop rate, the jitter of package arrival (the
//! time between consecutive packages minus the 2 ms period), the time
//! `servo_to` takes, and packages the loop missed (gaps in the
//! controller's timestamp).
//!
//! `cargo bench -p cordvip-rtde --bench rtde_loop [-- --quick]`

use std::time::{Duration, Instant};

use cordvip_rtde::UrArm;
use cordvip_rtde::fake::{FakeUr, FakeUrConfig};
use cordvip_telemetry::percentile;

const PACKAGE_TIMEOUT: Duration = Duration::from_millis(100);

fn report(name: &str, mut samples_us: Vec<f64>) {
    samples_us.sort_by(f64::total_cmp);
    println!(
        "{name:<36} p50 {:>7.1} µs  p99 {:>7.1} µs  max {:>7.1} µs",
        percentile(&samples_us, 0.5).unwrap_or(f64::NAN),
        percentile(&samples_us, 0.99).unwrap_or(f64::NAN),
        samples_us.last().copied().unwrap_or(0.0)
    );
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let quick = std::env::args().any(|a| a == "--quick");
    let cycles = if quick { 1_000 } else { 10_000 };
    let fake = FakeUr::start(FakeUrConfig::e_series())?;
    let mut arm = UrArm::connect(fake.arm_config())?;
    let period_secs = 1.0 / arm.frequency_hz();
    let start = arm.read_state()?.q_rad;

    let mut arrivals = Vec::with_capacity(cycles);
    let mut controller_times = Vec::with_capacity(cycles);
    let mut send_us = Vec::with_capacity(cycles);
    for _ in 0..100 {
        arm.wait_next_state(PACKAGE_TIMEOUT)?;
    }
    let started = Instant::now();
    for step in 0..cycles {
        let state = arm.wait_next_state(PACKAGE_TIMEOUT)?;
        arrivals.push(state.received_at);
        controller_times.push(state.controller_time_secs);
        let mut target = start;
        target[5] += 0.05 * (step as f64 * period_secs * 2.0).sin();
        let t0 = Instant::now();
        arm.servo_to(target)?;
        send_us.push(t0.elapsed().as_secs_f64() * 1e6);
    }
    let elapsed = started.elapsed().as_secs_f64();
    arm.close()?;

    let jitter_us: Vec<f64> = arrivals
        .windows(2)
        .map(|w| ((w[1] - w[0]).as_secs_f64() - period_secs).abs() * 1e6)
        .collect();
    let missed: usize = controller_times
        .windows(2)
        .map(|w| (((w[1] - w[0]) / period_secs).round() as usize).saturating_sub(1))
        .sum();

    println!(
        "RTDE servo loop against the fake e-Series controller ({} Hz)",
        1.0 / period_secs
    );
    println!(
        "achieved {:.1} cycles/s over {:.2} s ({cycles} cycles, {missed} packages missed)",
        cycles as f64 / elapsed,
        elapsed
    );
    report("arrival jitter |Δt − 2 ms|", jitter_us);
    report("servo_to (checks + send)", send_us);
    Ok(())
}
