//! `cordvip pointcloud <tool>` on real .npy files, through the built binary.

// Test helpers fail the test by panicking, as assertions do.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use npyz::WriterBuilder;

struct Scratch(PathBuf);

impl Scratch {
    fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("cordvip-cli-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }
    fn path(&self, file: &str) -> PathBuf {
        self.0.join(file)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn write_npy<T: npyz::AutoSerialize + Copy>(path: &Path, shape: &[u64], values: &[T]) {
    let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut writer = npyz::WriteOptions::new()
        .default_dtype()
        .shape(shape)
        .writer(file)
        .begin_nd()
        .unwrap();
    writer.extend(values.iter().copied()).unwrap();
    writer.finish().unwrap();
}

fn read_npy(path: &Path) -> (Vec<u64>, Vec<f32>) {
    let bytes = std::fs::read(path).unwrap();
    let npy = npyz::NpyFile::new(&bytes[..]).unwrap();
    let shape = npy.shape().to_vec();
    (shape, npy.into_vec::<f32>().unwrap())
}

fn sidecar(out: &Path) -> serde_json::Value {
    let mut path = out.as_os_str().to_owned();
    path.push(".json");
    serde_json::from_str(&std::fs::read_to_string(PathBuf::from(path)).unwrap()).unwrap()
}

fn cordvip(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cordvip"))
        .args(args)
        .output()
        .unwrap()
}

fn ok(output: Output) -> Output {
    assert!(
        output.status.success(),
        "cordvip failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    output
}

fn cup_obj() -> String {
    concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/objects/cup.obj").to_owned()
}

fn s(path: &Path) -> &str {
    path.to_str().unwrap()
}

#[test]
fn hand_object_and_contact_build_a_frame_of_the_dataset() {
    let dir = Scratch::new("dataset");
    let (joints, hand, poses, object, contact) = (
        dir.path("q.npy"),
        dir.path("hand.npy"),
        dir.path("poses.npy"),
        dir.path("object.npy"),
        dir.path("contact.npy"),
    );
    let mut q = vec![0.0f64; 44];
    q[22 + 16] = 0.5;
    write_npy(&joints, &[2, 22], &q);
    ok(cordvip(&[
        "pointcloud",
        "hand",
        "--joints",
        s(&joints),
        "--out",
        s(&hand),
        "--mode",
        "fixed",
        "--hand-points",
        "512",
    ]));
    let (shape, values) = read_npy(&hand);
    assert_eq!(shape, [2, 512, 3]);
    assert_ne!(values[..1536], values[1536..]);
    let meta = sidecar(&hand);
    assert_eq!(meta["mode"], "fixed");
    assert_eq!(meta["num_points"], 512);

    // Place the cup where the first hand cloud is, so that they touch.
    let mut centre = [0.0f64; 3];
    for p in values[..1536].chunks_exact(3) {
        for k in 0..3 {
            centre[k] += f64::from(p[k]) / 512.0;
        }
    }
    let mut pose = vec![0.0f64; 32];
    for t in 0..2 {
        for k in 0..4 {
            pose[t * 16 + k * 5] = 1.0;
        }
        for k in 0..3 {
            pose[t * 16 + k * 4 + 3] = centre[k];
        }
    }
    write_npy(&poses, &[2, 4, 4], &pose);
    ok(cordvip(&[
        "pointcloud",
        "object",
        "--model",
        &cup_obj(),
        "--poses",
        s(&poses),
        "--points",
        "256",
        "--out",
        s(&object),
    ]));
    let (shape, _) = read_npy(&object);
    assert_eq!(shape, [2, 256, 3]);
    assert_eq!(sidecar(&object)["object_points"][0], 256);

    ok(cordvip(&[
        "pointcloud",
        "contact",
        "--hand",
        s(&hand),
        "--object",
        s(&object),
        "--out",
        s(&contact),
    ]));
    let (shape, values) = read_npy(&contact);
    assert_eq!(shape, [2, 256]);
    assert!(values.iter().all(|c| (0.0..=1.0).contains(c)));
    assert!(values.iter().any(|&c| c > 0.5), "the cup overlaps the hand");
    assert_eq!(sidecar(&contact)["gamma"], 1.0);
}

#[test]
fn scene_cloud_from_a_depth_image() {
    let dir = Scratch::new("scene");
    let (depth, k, camera, out) = (
        dir.path("depth.npy"),
        dir.path("k.npy"),
        dir.path("camera.npy"),
        dir.path("scene.npy"),
    );
    write_npy(&depth, &[48, 64], &vec![500u16; 48 * 64]);
    write_npy(
        &k,
        &[3, 3],
        &[60.0f64, 0.0, 32.0, 0.0, 60.0, 24.0, 0.0, 0.0, 1.0],
    );
    // Looking straight down from z = 0.7 above the workspace box.
    let camera_in_base = [
        1.0f64, 0.0, 0.0, -0.15, 0.0, -1.0, 0.0, -0.55, 0.0, 0.0, -1.0, 0.7, 0.0, 0.0, 0.0, 1.0,
    ];
    write_npy(&camera, &[4, 4], &camera_in_base);
    ok(cordvip(&[
        "pointcloud",
        "scene",
        "--depth",
        s(&depth),
        "--intrinsics",
        s(&k),
        "--camera-in-base",
        s(&camera),
        "--points",
        "128",
        "--out",
        s(&out),
    ]));
    let (shape, values) = read_npy(&out);
    assert_eq!(shape, [128, 3]);
    assert!(values.chunks_exact(3).all(|p| (p[2] - 0.2).abs() < 1e-4));
    assert!(sidecar(&out)["points_in_box"].as_u64().unwrap() > 128);
}

#[test]
fn bad_inputs_name_the_flag_and_fail_without_a_panic() {
    let dir = Scratch::new("bad");
    let (joints, out, poses) = (
        dir.path("q.npy"),
        dir.path("out.npy"),
        dir.path("poses.npy"),
    );
    write_npy(&joints, &[21], &[0.0f64; 21]);
    let output = cordvip(&[
        "pointcloud",
        "hand",
        "--joints",
        s(&joints),
        "--out",
        s(&out),
    ]);
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("--joints") && stderr.contains("(22,)"),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");

    let mut not_rigid = [0.0f64; 16];
    not_rigid[0] = 2.0;
    write_npy(&poses, &[4, 4], &not_rigid);
    let output = cordvip(&[
        "pointcloud",
        "object",
        "--model",
        &cup_obj(),
        "--poses",
        s(&poses),
        "--out",
        s(&out),
    ]);
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("pose 0") && stderr.contains("not a rotation"),
        "{stderr}"
    );

    let output = cordvip(&[
        "pointcloud",
        "hand",
        "--joints",
        s(&dir.path("missing.npy")),
        "--out",
        s(&out),
    ]);
    assert!(String::from_utf8_lossy(&output.stderr).contains("missing.npy"));

    let output = cordvip(&[
        "pointcloud",
        "hand",
        "--joints",
        s(&joints),
        "--out",
        s(&out),
        "--mode",
        "best",
    ]);
    assert!(!output.status.success());
    assert!(String::from_utf8_lossy(&output.stderr).contains("--mode"));
}

#[test]
fn help_documents_every_option_and_its_default() {
    for (tool, needles) in [
        (
            "hand",
            &["--mode", "[default: fps]", "[default: 1024]", "--seed"][..],
        ),
        ("object", &["--points", "--seed", "[default: 0]"][..]),
        (
            "contact",
            &["--gamma", "[default: 1]", "[default: 10]", "[default: 30]"][..],
        ),
        (
            "scene",
            &["--crop-min", "--depth-unit-m", "[default: 0.001]"][..],
        ),
    ] {
        let output = ok(cordvip(&["pointcloud", tool, "--help"]));
        let help = String::from_utf8_lossy(&output.stdout);
        for needle in needles {
            assert!(
                help.contains(needle),
                "{tool} --help lacks {needle:?}:\n{help}"
            );
        }
    }
}
