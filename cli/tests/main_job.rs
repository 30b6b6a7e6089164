//! The README's main job, `cordvip up`, runs to completion: the embedded
//! stack starts, reports SERVING, and the demonstration client gets every
//! reply over gRPC.

// Test helpers fail the test by panicking, as assertions do.
#![allow(clippy::unwrap_used)]

use std::process::Command;

#[test]
fn up_runs_the_demonstration_against_the_embedded_stack() {
    let output = Command::new(env!("CARGO_BIN_EXE_cordvip"))
        .args(["up", "--listen", "127.0.0.1:0"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "cordvip up failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    for call in [
        "HandCloud (  fps)",
        "HandCloud (fixed)",
        "RegisterObject",
        "InteractionCloud",
        "SceneCloud",
    ] {
        assert!(stdout.contains(call), "no {call} line in:\n{stdout}");
    }
    assert!(stdout.contains("contact peak"), "{stdout}");
}
