//! LEAP Hand read-write cycle over the fake bus on a pty: one fast sync
//! read of position/velocity/current for 16 motors plus one sync write of
//! 16 goal positions, the loop a teleoperation or policy step runs.
//!
//! A pty moves bytes at memory speed, so the measured figure is the
//! driver's and the fake's own cost. A real 4 Mbaud bus adds the wire time
//! of the same packets, printed beside it, plus the motors' return delay
//! and the USB adapter's latency.
//!
//! `cargo bench -p cordvip-dynamixel --bench leap_cycle [-- --quick]`

use std::time::{Duration, Instant};

use cordvip_dynamixel::bus::{DEFAULT_BAUD_RATE, fast_sync_read_reply_bytes, wire_time};
use cordvip_dynamixel::fake::FakeBus;
use cordvip_dynamixel::instruction;
use cordvip_dynamixel::leap::MOTOR_COUNT;
use cordvip_dynamixel::{BusConfig, LeapConfig, LeapHand};
use cordvip_telemetry::percentile;

fn report(name: &str, mut samples: Vec<Duration>) {
    samples.sort();
    println!(
        "{name:<34} p50 {:>7.1} µs  p99 {:>7.1} µs  max {:>7.1} µs  ({} cycles)",
        percentile(&samples, 0.5).unwrap_or_default().as_secs_f64() * 1e6,
        percentile(&samples, 0.99).unwrap_or_default().as_secs_f64() * 1e6,
        samples.last().map_or(0.0, |d| d.as_secs_f64() * 1e6),
        samples.len()
    );
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let quick = std::env::args().any(|a| a == "--quick");
    let cycles = if quick { 500 } else { 5_000 };
    let bus = FakeBus::leap()?;
    let mut config = LeapConfig::new(BusConfig::new(bus.port_path()));
    config.return_delay_us = Some(0);
    let mut hand = LeapHand::connect(config)?;

    let mut target = [0.0; MOTOR_COUNT];
    for _ in 0..100 {
        hand.read_state()?;
        hand.command_position(target)?;
    }
    let mut cycle = Vec::with_capacity(cycles);
    let mut reads = Vec::with_capacity(cycles);
    let mut writes = Vec::with_capacity(cycles);
    let started = Instant::now();
    for step in 0..cycles {
        let t0 = Instant::now();
        let state = hand.read_state()?;
        let t1 = Instant::now();
        for (joint, q) in target.iter_mut().enumerate() {
            *q = 0.3 * ((step as f64) * 0.01 + joint as f64).sin().abs();
        }
        hand.command_position(target)?;
        let t2 = Instant::now();
        std::hint::black_box(state);
        reads.push(t1 - t0);
        writes.push(t2 - t1);
        cycle.push(t2 - t0);
    }
    let elapsed = started.elapsed();

    let ids: Vec<u8> = (0..MOTOR_COUNT as u8).collect();
    let request = instruction::fast_sync_read(126, 10, &ids)?.len();
    let reply = fast_sync_read_reply_bytes(MOTOR_COUNT, 10);
    let goals: Vec<(u8, [u8; 4])> = ids.iter().map(|&id| (id, 2048u32.to_le_bytes())).collect();
    let goal_refs: Vec<(u8, &[u8])> = goals.iter().map(|(id, d)| (*id, &d[..])).collect();
    let write = instruction::sync_write(116, 4, &goal_refs)?.len();
    let wire = wire_time(request + reply + write, DEFAULT_BAUD_RATE);

    println!("LEAP cycle over the pty fake (16 motors, return delay 0)");
    report("fast sync read (126, 10 B × 16)", reads);
    report("sync write goal positions", writes);
    report("read + write cycle", cycle);
    println!(
        "achieved {:.0} cycles/s over {:.2} s",
        cycles as f64 / elapsed.as_secs_f64(),
        elapsed.as_secs_f64()
    );
    println!(
        "wire time at {} baud: request {request} B + reply {reply} B + sync write {write} B = {} B → {:.1} µs a cycle (≤ {:.0} cycles/s before USB latency)",
        DEFAULT_BAUD_RATE,
        request + reply + write,
        wire.as_secs_f64() * 1e6,
        1.0 / wire.as_secs_f64()
    );
    Ok(())
}
