//! The fake controller validated by the official-SDK peer: ur_rtde's
//! dashboard, receive and control interfaces connect to it as a robot,
//! ur_rtde uploads its own control script, and 250 servoJ calls at 2 ms
//! move the fake's joints.
//!
//! ur_rtde has fixed ports, so this test binds 30004, 29999 and 30003 on
//! 127.0.0.1 (and is the only test that does).
#![allow(clippy::unwrap_used, clippy::expect_used)]

#[path = "../../dynamixel/tests/peers/python.rs"]
mod python;

use std::time::Duration;

use cordvip_rtde::fake::{FakeUr, FakeUrConfig};

#[test]
fn ur_rtde_drives_the_fake_controller() {
    let fake = FakeUr::start(FakeUrConfig {
        rtde_port: 30004,
        dashboard_port: 29999,
        script_port: 30003,
        ..FakeUrConfig::e_series()
    })
    .expect("the fixed ur_rtde ports 30004/29999/30003 must be free");
    let Some(peer) = python::run_peer(
        "ur_rtde_drives_the_fake_controller",
        "ur_rtde_against_fake.py",
        &[],
        Duration::from_secs(60),
    ) else {
        return;
    };
    let numbers =
        |key: &str| -> Vec<f64> { peer.field(key).iter().map(|w| w.parse().unwrap()).collect() };
    assert_eq!(
        peer.field("polyscope"),
        [FakeUrConfig::e_series().polyscope_version]
    );
    assert_eq!(numbers("safety_mode"), [1.0]);
    assert_eq!(numbers("robot_mode"), [7.0]);
    assert_eq!(peer.field("timestamp_advances"), ["True"]);
    assert_eq!(peer.field("program_running"), ["True"]);
    assert_eq!(numbers("start_q"), FakeUrConfig::e_series().initial_q_rad);

    // ur_rtde's script was uploaded (not ours) and its servoJ targets drove
    // the fake to where ur_rtde commanded.
    let scripts = fake.scripts();
    assert!(!scripts.is_empty());
    assert!(
        scripts
            .iter()
            .all(|s| s != cordvip_rtde::registers::CONTROL_SCRIPT)
    );
    let commanded = numbers("commanded_q");
    let targets = fake.servo_targets();
    // The fake logs the target its control tick reads; a loaded machine
    // ticks less often and later targets overwrite earlier ones in the
    // registers (as on a robot), so the count varies; the path may not.
    eprintln!("{} control ticks servoed", targets.len());
    assert!(!targets.is_empty(), "no servoJ target reached the fake");
    assert!(
        targets.windows(2).all(|w| w[1][0] >= w[0][0]),
        "shoulder_pan targets went back along a forward path"
    );
    let last = targets.last().unwrap();
    for joint in 0..6 {
        assert!(
            (last[joint] - commanded[joint]).abs() < 1e-12,
            "joint {joint}"
        );
    }
    let final_q = numbers("final_q");
    let start = FakeUrConfig::e_series().initial_q_rad;
    // 250 × 0.4 mrad = 0.1 rad commanded; servoStop halts on the way there
    // (the lag behind the target is up to lookahead × speed).
    assert!(
        final_q[0] - start[0] > 0.05,
        "shoulder_pan moved {}",
        final_q[0] - start[0]
    );
    assert!(
        start[2] - final_q[2] > 0.05,
        "elbow moved {}",
        start[2] - final_q[2]
    );
    assert!(
        (final_q[1] - start[1]).abs() < 1e-9,
        "an uncommanded joint stayed"
    );
}
