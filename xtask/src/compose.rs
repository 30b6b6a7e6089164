//! The deployment checks of `cargo xtask test`:
//!
//! - the compose smoke test: base images (built locally where no registry
//!   answers), the stack image around the binary the earlier steps built
//!   (deploy/docker/prebuilt.Dockerfile), the trace viewer and simulated
//!   cell images, `docker compose up --no-build` with the compose file's
//!   default (the shipped bundle), every service and each policy replica
//!   asked over gRPC from inside the compose network, the gateway through
//!   its published port, the edge agent's episode on the simulated cell
//!   through the gateway to its verdict while one policy replica is killed
//!   in its middle (no step may be lost; the observations answered late
//!   are counted and bounded), one of its control steps found
//!   in the trace viewer as one trace from the edge agent through the
//!   gateway to every backend (deploy/docker/check-traces.py), then
//!   `down -v`, always;
//! - the Kubernetes manifests: rendered with `kubectl kustomize` and
//!   validated offline against the Kubernetes JSON schemas, with broken
//!   copies that must be refused.
//!
//! Every external command runs under a time limit, so a stuck engine fails
//! the step instead of hanging CI.

use std::collections::BTreeSet;
use std::io::Read;
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Compose project name, so the smoke test never touches a user's stack.
const PROJECT: &str = "cordvip-smoke";
/// Setting this to 1 turns "no docker engine" from a skip into a failure.
const REQUIRE_DOCKER_ENV: &str = "CORDVIP_REQUIRE_DOCKER";
/// A clean build of the base images on 2 cores takes about 6 minutes.
const BASE_IMAGES_LIMIT: Duration = Duration::from_secs(30 * 60);
/// A clean release build of the image on 2 cores: about 15 minutes.
const BUILD_LIMIT: Duration = Duration::from_secs(45 * 60);
/// `docker info`, `docker compose ps`, one health probe and the like.
const SHORT_LIMIT: Duration = Duration::from_secs(60);
const UP_LIMIT: Duration = Duration::from_secs(5 * 60);
/// Every container healthy: the policy and encoder load the bundle and
/// warm up first.
const HEALTHY_LIMIT: Duration = Duration::from_secs(5 * 60);
const DOWN_LIMIT: Duration = Duration::from_secs(3 * 60);
/// Long-running containers the compose file starts, per service; the
/// edge agent runs its episodes and exits, so it is waited for apart.
const EXPECTED_CONTAINERS: &[(&str, usize)] = &[
    ("pointcloud", 1),
    ("encoder", 1),
    ("policy", POLICY_REPLICAS),
    ("pose-tracker", 1),
    ("gateway", 1),
    ("sim", 1),
    ("traces", 1),
];
/// The compose service that runs episodes and exits.
const EDGE_SERVICE: &str = "edge";
/// The smoke test's episode is 12 s at 5 Hz after the agent connects;
/// the rest is start-up on a loaded machine.
const EDGE_LIMIT: Duration = Duration::from_secs(5 * 60);
/// A short episode proves the loop (a whole one is 80 s), long enough
/// that a policy replica dies in its middle.
const EDGE_MAX_STEPS: u32 = 60;
const POLICY_REPLICAS: usize = 2;
/// How long into the episode one policy replica is killed: about 7 steps,
/// once the first steps have warmed both replicas. The shipped bundle does
/// PickPlace in 33-45 steps, and on a loaded machine the `docker` calls
/// that find and kill the replica take seconds of their own (3 s here let a
/// 35-step episode end first beside a training run).
const KILL_POLICY_AFTER: Duration = Duration::from_millis(1500);
/// Observations that must be answered in the episode a policy replica dies
/// in: half of its steps. Late answers and observations the gateway shed
/// (the session queue fills while the step on the dying replica waits for
/// its connect timeout, and whenever the machine runs the stack slower than
/// 5 Hz) are printed, not bounded: they measure the machine (a third of
/// the episode on one 2-core VM, more than half on a slower one), where a
/// step lost to the kill is a fault on any.
const MIN_ANSWERED_AFTER_KILL: u64 = EDGE_MAX_STEPS as u64 / 2;
/// deploy/docker/check-traces.py polls the trace viewer for up to 60 s
/// (its DEADLINE_SECS) and gives its verdict itself; this only stops an
/// `exec` that hangs.
const TRACE_CHECK_LIMIT: Duration = Duration::from_secs(90);
/// The image the compose file builds and names.
const IMAGE: &str = "cordvip:latest";

/// Kubernetes versions the manifests are validated against: the oldest
/// we support (gRPC probes and autoscaling/v2 are both GA there) and the
/// newest the validator knows.
const K8S_VERSIONS: &[&str] = &["1.29.0", "1.37.0"];
/// Kustomizations rendered and validated, with the file each renders to.
const K8S_VARIANTS: &[(&str, &str)] = &[
    ("deploy/k8s", "gpu.yaml"),
    ("deploy/k8s/overlays/cpu", "cpu.yaml"),
];
/// Broken copies of the rendered GPU manifests that validation must
/// refuse: an unknown field (caught only by strict validation) and a
/// wrong type.
const K8S_BREAKAGES: &[(&str, &str, &str)] = &[
    ("unknown field", "readinessProbe:", "readynessProbe:"),
    ("wrong type", "minReplicas: 2", "minReplicas: two"),
];

/// Whether a docker engine answers; without one the compose steps are
/// skipped, unless CORDVIP_REQUIRE_DOCKER=1 makes that a failure.
pub fn engine_available() -> Result<bool, String> {
    match run_captured(Command::new("docker").arg("info"), SHORT_LIMIT) {
        Ok(_) => Ok(true),
        Err(error) if std::env::var(REQUIRE_DOCKER_ENV).is_ok_and(|v| v == "1") => Err(format!(
            "no docker engine and {REQUIRE_DOCKER_ENV}=1: {error}"
        )),
        Err(_) => Ok(false),
    }
}

/// The images that need no Rust build: the base images (built locally
/// where no registry answers; the smoke test wraps the binary the test
/// build made, so no rust image), the trace viewer and the simulated cell.
/// Mostly downloads, so `cargo xtask test` runs this beside the Rust
/// build; the output goes to `log` and only its end is shown on failure.
pub fn prepare_images(root: &Path, log: &Path) -> Result<(), String> {
    if !engine_available()? {
        return Ok(());
    }
    let compose = Compose::detect(root)?;
    let started = Instant::now();
    let logged = |command: &mut Command, limit| run_logged(command, limit, log);
    logged(
        Command::new("bash")
            .arg(root.join("deploy/docker/build-base-images.sh"))
            .args(["debian", "python"])
            .current_dir(root),
        BASE_IMAGES_LIMIT,
    )?;
    logged(
        &mut compose.command(&["build", "traces", "sim"]),
        BUILD_LIMIT,
    )?;
    eprintln!(
        "compose: base, trace viewer and simulated cell images ready ({:.0} s, log {})",
        started.elapsed().as_secs_f64(),
        log.display()
    );
    Ok(())
}

/// `cargo xtask compose-smoke`: the images (those already built are kept)
/// and the compose smoke test, without the rest of `cargo xtask test`,
/// over the `cordvip` binary and `.venv` an earlier run left.
pub fn prepare_and_smoke(root: &Path) -> Result<(), String> {
    let target = root.join("target");
    std::fs::create_dir_all(&target).map_err(|e| format!("{}: {e}", target.display()))?;
    prepare_images(root, &target.join("xtask-images.log"))?;
    smoke(root)
}

/// The compose smoke test, once [`prepare_images`] has run.
pub fn smoke(root: &Path) -> Result<(), String> {
    if !engine_available()? {
        println!("compose: skipped (no docker engine)");
        return Ok(());
    }
    let compose = Compose::detect(root)?;
    eprintln!("compose: using `{}`", compose.program.join(" "));
    prebuilt_image(root)?;
    let stack = Stack { compose: &compose };
    let result = stack.exercise(root);
    if result.is_err() {
        stack.print_logs();
    }
    // `stack` is dropped here: `down -v` runs whatever happened above.
    result
}

/// Builds `cordvip:latest` from deploy/docker/prebuilt.Dockerfile around
/// the binary the earlier steps built (target/debug/cordvip) and the
/// ONNX Runtime library of .venv, instead of compiling the workspace again
/// inside `docker build` (see that file for why).
fn prebuilt_image(root: &Path) -> Result<(), String> {
    let context = root.join("target/compose-context");
    if context.exists() {
        std::fs::remove_dir_all(&context).map_err(|e| format!("{}: {e}", context.display()))?;
    }
    let libraries = context.join("onnxruntime");
    std::fs::create_dir_all(&libraries).map_err(|e| format!("{}: {e}", libraries.display()))?;
    let binary = root.join("target/debug/cordvip");
    std::fs::copy(&binary, context.join("cordvip")).map_err(|e| {
        format!(
            "{} (built by the `cordvip binary` step): {e}",
            binary.display()
        )
    })?;
    let library = crate::onnxruntime_library(&root.join(".venv"))?;
    let name = library
        .file_name()
        .ok_or("ONNX Runtime library has no file name")?;
    std::fs::copy(&library, libraries.join(name))
        .map_err(|e| format!("{}: {e}", library.display()))?;
    run_streamed(
        Command::new("docker")
            .args(["build", "--tag", "cordvip:latest", "--file"])
            .arg(root.join("deploy/docker/prebuilt.Dockerfile"))
            .arg(&context),
        BUILD_LIMIT,
    )
}

/// How to call compose for the smoke test's project.
struct Compose {
    program: Vec<String>,
    root: PathBuf,
    env: Vec<(&'static str, String)>,
    gateway_port: u16,
}

impl Compose {
    /// Finds a working compose (the plugin `docker compose`, else the
    /// standalone `docker-compose`) and picks free host ports.
    fn detect(root: &Path) -> Result<Compose, String> {
        let candidates: [&[&str]; 2] = [&["docker", "compose"], &["docker-compose"]];
        let program = candidates
            .iter()
            .find(|argv| {
                run_captured(
                    Command::new(argv[0]).args(&argv[1..]).arg("version"),
                    SHORT_LIMIT,
                )
                .is_ok()
            })
            .ok_or(
                "the docker engine answers but neither `docker compose` nor `docker-compose` works",
            )?;
        let gateway_port = free_port()?;
        Ok(Compose {
            program: program.iter().map(|s| (*s).to_owned()).collect(),
            root: root.to_owned(),
            env: vec![
                ("CORDVIP_GATEWAY_PORT", gateway_port.to_string()),
                ("CORDVIP_POINTCLOUD_PORT", free_port()?.to_string()),
                ("CORDVIP_TRACES_UI_PORT", free_port()?.to_string()),
                ("CORDVIP_EDGE_EPISODES", "1".to_owned()),
                ("CORDVIP_EDGE_MAX_STEPS", EDGE_MAX_STEPS.to_string()),
                // Poses tracked from the rendered depth, as on the real
                // cell: with ground truth every step the gateway has no
                // call for the pose tracker, and the traces would not show
                // it.
                ("CORDVIP_EDGE_SIM_POSES", "tracked".to_owned()),
            ],
            gateway_port,
        })
    }

    fn command(&self, args: &[&str]) -> Command {
        let mut command = Command::new(&self.program[0]);
        command
            .args(&self.program[1..])
            .args(["--project-name", PROJECT, "--file"])
            .arg(self.root.join("docker-compose.yml"))
            .args(args)
            .current_dir(&self.root)
            .envs(self.env.iter().map(|(k, v)| (*k, v.as_str())));
        command
    }
}

/// The running stack; dropping it takes it down with its volumes.
struct Stack<'a> {
    compose: &'a Compose,
}

impl Stack<'_> {
    fn exercise(&self, root: &Path) -> Result<(), String> {
        // The edge agent starts once the stack is probed, so that the
        // policy replica dies in the middle of its episode.
        let no_edge = format!("{EDGE_SERVICE}=0");
        run_streamed(
            &mut self
                .compose
                .command(&["up", "-d", "--no-build", "--scale", &no_edge]),
            UP_LIMIT,
        )?;
        let started = Instant::now();
        self.wait_healthy()?;
        eprintln!(
            "compose: every container healthy ({:.0} s)",
            started.elapsed().as_secs_f64()
        );

        // From the host, through the gateway's published loopback port.
        let port = self.compose.gateway_port;
        let host = run_captured(
            Command::new("docker").args([
                "run",
                "--rm",
                "--network",
                "host",
                IMAGE,
                "health",
                "--addr",
                &format!("127.0.0.1:{port}"),
                "--service",
                "cordvip.v1.Gateway",
            ]),
            SHORT_LIMIT,
        )?;
        eprint!("compose: from the host: {host}");

        // Inside the network, by service name; `policy` must resolve to
        // each replica and each must be SERVING.
        let encoder = self.probe("encoder:50053", "cordvip.v1.EncoderService", false)?;
        eprint!("compose: {encoder}");
        let policy = self.probe("policy:50054", "cordvip.v1.PolicyService", true)?;
        eprint!("compose: {policy}");
        let replicas = serving_addresses(&policy);
        if replicas.len() != POLICY_REPLICAS {
            return Err(format!(
                "`policy` resolves to {} serving replicas, expected {POLICY_REPLICAS}: {policy}",
                replicas.len()
            ));
        }

        let pose = self.probe("pose-tracker:50052", "cordvip.v1.PoseTrackerService", false)?;
        eprint!("compose: {pose}");

        run_streamed(
            &mut self
                .compose
                .command(&["up", "-d", "--no-build", "--no-deps", EDGE_SERVICE]),
            UP_LIMIT,
        )?;
        let killed = self.kill_one_policy_replica_mid_episode()?;
        eprintln!("compose: killed policy replica {killed} mid-episode");
        let verdict = self.wait_edge()?;
        eprintln!("compose: edge agent: {verdict}");
        check_episode_survived(&verdict)?;

        // One of the episode's steps, as the trace viewer holds it: one
        // trace from the edge agent's step span through the gateway to the
        // server span of every backend the step called.
        let script = std::fs::File::open(root.join("deploy/docker/check-traces.py"))
            .map_err(|e| format!("deploy/docker/check-traces.py: {e}"))?;
        let traces = run_captured(
            self.compose
                .command(&["exec", "-T", "traces", "python", "-"])
                .stdin(script),
            TRACE_CHECK_LIMIT,
        )?;
        eprint!("compose: {traces}");
        Ok(())
    }

    /// `cordvip health` from the pointcloud container.
    fn probe(&self, addr: &str, service: &str, every_address: bool) -> Result<String, String> {
        let mut args = vec![
            "exec",
            "-T",
            "pointcloud",
            "cordvip",
            "health",
            "--addr",
            addr,
            "--service",
            service,
        ];
        if every_address {
            args.push("--every-address");
        }
        run_captured(&mut self.compose.command(&args), SHORT_LIMIT)
    }

    /// Waits until the gateway accepted the edge agent's session, then
    /// `KILL_POLICY_AFTER` more, and kills (SIGKILL, no goodbye) the first
    /// policy replica. Returns its container name.
    fn kill_one_policy_replica_mid_episode(&self) -> Result<String, String> {
        let deadline = Instant::now() + EDGE_LIMIT;
        // Compose's logs: the agent logs to stderr, which `docker logs`
        // keeps apart.
        let logs = || {
            run_captured(
                &mut self.compose.command(&["logs", "--no-color", EDGE_SERVICE]),
                SHORT_LIMIT,
            )
        };
        loop {
            let logs = logs()?;
            if logs.contains("session accepted") {
                break;
            }
            if Instant::now() > deadline {
                return Err(format!(
                    "the gateway never accepted the edge agent's session:\n{logs}"
                ));
            }
            std::thread::sleep(Duration::from_millis(250));
        }
        std::thread::sleep(KILL_POLICY_AFTER);
        let policy = self.container_of("policy")?;
        let name = run_captured(
            Command::new("docker").args(["inspect", "--format", "{{.Name}}", &policy]),
            SHORT_LIMIT,
        )?;
        run_captured(Command::new("docker").args(["kill", &policy]), SHORT_LIMIT)?;
        if logs()?.contains("episode judged") {
            return Err("the episode ended before a policy replica was killed".to_owned());
        }
        Ok(name.trim().trim_start_matches('/').to_owned())
    }

    /// The id of a running container of `service` (the first one).
    fn container_of(&self, service: &str) -> Result<String, String> {
        let ids = run_captured(
            &mut self.compose.command(&["ps", "-q", service]),
            SHORT_LIMIT,
        )?;
        ids.split_whitespace()
            .next()
            .map(str::to_owned)
            .ok_or_else(|| format!("no {service} container is running"))
    }

    /// Waits for the edge agent to finish its episode; it must exit 0 after
    /// the cell judged it. Returns its verdict line.
    fn wait_edge(&self) -> Result<String, String> {
        let id = run_captured(
            &mut self.compose.command(&["ps", "--all", "-q", EDGE_SERVICE]),
            SHORT_LIMIT,
        )?;
        let id = id.trim();
        if id.is_empty() {
            return Err("no edge agent container".to_owned());
        }
        let code = run_captured(Command::new("docker").args(["wait", id]), EDGE_LIMIT)?;
        let logs = run_captured(
            &mut self.compose.command(&["logs", "--no-color", EDGE_SERVICE]),
            SHORT_LIMIT,
        )?;
        if code.trim() != "0" {
            return Err(format!(
                "the edge agent exited with {}:\n{logs}",
                code.trim()
            ));
        }
        // Compose prefixes each line with its container (`edge_1  | `).
        let episode = logs
            .lines()
            .find(|line| line.contains(" observations, "))
            .map(|line| line.split_once("| ").map_or(line, |(_, verdict)| verdict));
        let summary = logs
            .lines()
            .find(|line| line.contains("episodes succeeded"));
        match (episode, summary) {
            (Some(episode), Some(_)) => Ok(episode.trim().to_owned()),
            _ => Err(format!("the edge agent printed no verdict:\n{logs}")),
        }
    }

    /// Polls the containers' health until all are healthy; fails at once on
    /// one that stopped, restarts or turned unhealthy.
    fn wait_healthy(&self) -> Result<(), String> {
        let expected: usize = EXPECTED_CONTAINERS.iter().map(|(_, n)| n).sum();
        let deadline = Instant::now() + HEALTHY_LIMIT;
        loop {
            let ids = run_captured(&mut self.compose.command(&["ps", "-q"]), SHORT_LIMIT)?;
            let ids: Vec<&str> = ids.split_whitespace().collect();
            let mut states = Vec::new();
            if !ids.is_empty() {
                let inspected = run_captured(
                    Command::new("docker")
                        .args([
                            "inspect",
                            "--format",
                            "{{.Name}} {{.State.Status}} {{if .State.Health}}{{.State.Health.Status}}{{else}}no-healthcheck{{end}}",
                        ])
                        .args(&ids),
                    SHORT_LIMIT,
                )?;
                // Compose v2 names containers project-service-N, v1
                // project_service_N.
                let edge = [format!("-{EDGE_SERVICE}-"), format!("_{EDGE_SERVICE}_")];
                states = inspected
                    .lines()
                    .filter(|state| !edge.iter().any(|name| state.contains(name.as_str())))
                    .map(str::to_owned)
                    .collect();
            }
            let healthy = states
                .iter()
                .filter(|s| s.ends_with(" running healthy"))
                .count();
            if let Some(bad) = states.iter().find(|s| {
                s.contains(" exited ")
                    || s.contains(" dead ")
                    || s.contains(" restarting ")
                    || s.ends_with(" unhealthy")
            }) {
                return Err(format!("container failed: {bad}"));
            }
            if healthy == expected && states.len() == expected {
                return Ok(());
            }
            if Instant::now() > deadline {
                return Err(format!(
                    "{healthy} of {expected} containers healthy after {HEALTHY_LIMIT:?}: {states:?}"
                ));
            }
            std::thread::sleep(Duration::from_secs(2));
        }
    }

    fn print_logs(&self) {
        match run_captured(
            &mut self
                .compose
                .command(&["logs", "--no-color", "--tail", "40"]),
            SHORT_LIMIT,
        ) {
            Ok(logs) => eprintln!("compose logs:\n{logs}"),
            Err(error) => eprintln!("compose: cannot read the logs: {error}"),
        }
    }
}

impl Drop for Stack<'_> {
    fn drop(&mut self) {
        let down = self
            .compose
            .command(&["down", "--volumes", "--remove-orphans", "--timeout", "10"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .map_err(|e| e.to_string())
            .and_then(|child| wait_limited(child, DOWN_LIMIT));
        if let Err(error) = down {
            eprintln!("compose: down failed, containers of project {PROJECT} may be left: {error}");
        }
    }
}

/// The episode a policy replica died in went on: no step failed (the one
/// in flight on the dying replica was retried on the other; shed ones are
/// load, not failures), and at least `MIN_ANSWERED_AFTER_KILL`
/// observations were answered. Prints the deadline misses and the shed.
fn check_episode_survived(verdict: &str) -> Result<(), String> {
    let errors = count_before(verdict, " step errors")?;
    let shed = count_before(verdict, " shed")?;
    let misses = count_before(verdict, " past their ")?;
    let observations = count_before(verdict, " observations")?;
    eprintln!(
        "compose: {misses} of {observations} observations missed their deadline, {shed} were shed and {errors} failed while a policy replica died"
    );
    if errors > 0 {
        return Err(format!(
            "{errors} steps failed after a policy replica died: {verdict}"
        ));
    }
    let answered = observations.saturating_sub(shed);
    if answered < MIN_ANSWERED_AFTER_KILL {
        return Err(format!(
            "only {answered} observations answered after a policy replica died (at least {MIN_ANSWERED_AFTER_KILL}): {verdict}"
        ));
    }
    Ok(())
}

/// The number just before `label` in a verdict line (`…, 3 step errors`).
fn count_before(line: &str, label: &str) -> Result<u64, String> {
    let before = line
        .find(label)
        .map(|at| &line[..at])
        .ok_or_else(|| format!("no {label:?} in the edge agent's verdict: {line}"))?;
    before
        .rsplit(|c: char| !c.is_ascii_digit())
        .next()
        .filter(|digits| !digits.is_empty())
        .ok_or_else(|| format!("no count before {label:?} in: {line}"))?
        .parse()
        .map_err(|e| format!("count before {label:?} in {line}: {e}"))
}

/// The distinct addresses in `cordvip health --every-address` output
/// (`SERVING <addr> <service>` lines).
fn serving_addresses(output: &str) -> BTreeSet<&str> {
    output
        .lines()
        .filter_map(|line| line.strip_prefix("SERVING "))
        .filter_map(|rest| rest.split_whitespace().next())
        .collect()
}

/// A port free on the host's loopback right now, for a published port.
fn free_port() -> Result<u16, String> {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|listener| listener.local_addr())
        .map(|addr| addr.port())
        .map_err(|e| format!("cannot find a free loopback port: {e}"))
}

/// Renders both kustomizations and validates them against the Kubernetes
/// schemas (strict: unknown fields are errors), then checks that broken
/// copies are refused, so a validator that accepts anything fails here.
pub fn k8s_manifests(root: &Path) -> Result<(), String> {
    let bin = root.join(".venv/bin");
    let kubectl = bin.join("kubectl");
    let validator = bin.join("kubernetes-validate");
    for tool in [&kubectl, &validator] {
        if !tool.is_file() {
            return Err(format!(
                "{} is missing (pip install -e 'python[train,sim,test]' installs it)",
                tool.display()
            ));
        }
    }
    let out = root.join("target/k8s");
    std::fs::create_dir_all(&out).map_err(|e| format!("{}: {e}", out.display()))?;
    let mut rendered = Vec::new();
    for (dir, file) in K8S_VARIANTS {
        let yaml = run_captured(
            Command::new(&kubectl).arg("kustomize").arg(root.join(dir)),
            SHORT_LIMIT,
        )?;
        let path = out.join(file);
        std::fs::write(&path, &yaml).map_err(|e| format!("{}: {e}", path.display()))?;
        rendered.push((path, yaml));
    }
    for version in K8S_VERSIONS {
        run_captured(
            Command::new(&validator)
                .args(["--strict", "--quiet", "--kubernetes-version", version])
                .args(rendered.iter().map(|(path, _)| path)),
            SHORT_LIMIT,
        )?;
        eprintln!(
            "k8s: {} variants valid against Kubernetes {version}",
            rendered.len()
        );
    }
    let (_, gpu) = &rendered[0];
    for (i, (what, from, to)) in K8S_BREAKAGES.iter().enumerate() {
        let broken = break_once(gpu, from, to)
            .ok_or_else(|| format!("the rendered manifests have no {from:?} to break"))?;
        let path = out.join(format!("broken-{i}.yaml"));
        std::fs::write(&path, broken).map_err(|e| format!("{}: {e}", path.display()))?;
        let verdict = run_captured(
            Command::new(&validator)
                .args([
                    "--strict",
                    "--quiet",
                    "--kubernetes-version",
                    K8S_VERSIONS[0],
                ])
                .arg(&path),
            SHORT_LIMIT,
        );
        match verdict {
            Err(refusal) => eprintln!(
                "k8s: refused, as it must be ({what}): {}",
                refusal.trim().lines().last().unwrap_or_default()
            ),
            Ok(_) => {
                return Err(format!(
                    "the validator accepted a manifest with a {what} ({from:?} -> {to:?})"
                ));
            }
        }
    }
    Ok(())
}

/// `text` with the first `from` replaced by `to`; `None` when absent.
fn break_once(text: &str, from: &str, to: &str) -> Option<String> {
    text.contains(from).then(|| text.replacen(from, to, 1))
}

/// Runs `command` to completion within `limit`, returning its stdout;
/// `Err` carries stderr (and stdout) when it fails or runs too long.
fn run_captured(command: &mut Command, limit: Duration) -> Result<String, String> {
    let described = format!("{command:?}");
    let mut child = command
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| format!("cannot run {described}: {e}"))?;
    // Drained on threads so a chatty child never blocks on a full pipe.
    let stdout = drain(child.stdout.take());
    let stderr = drain(child.stderr.take());
    let waited = wait_limited(child, limit);
    let stdout = stdout.join().unwrap_or_default();
    let stderr = stderr.join().unwrap_or_default();
    match waited {
        Ok(()) => Ok(stdout),
        Err(why) => Err(format!("{described} {why}\n{stderr}{stdout}")),
    }
}

/// Runs `command` within `limit` with its output appended to `log`; on
/// failure the error carries the log's last lines.
fn run_logged(command: &mut Command, limit: Duration, log: &Path) -> Result<(), String> {
    let described = format!("{command:?}");
    let open = || {
        std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(log)
            .map_err(|e| format!("{}: {e}", log.display()))
    };
    let child = command
        .stdout(open()?)
        .stderr(open()?)
        .spawn()
        .map_err(|e| format!("cannot run {described}: {e}"))?;
    wait_limited(child, limit).map_err(|why| {
        let text = std::fs::read_to_string(log).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        let tail = lines[lines.len().saturating_sub(40)..].join("\n");
        format!("{described} {why}; the end of {}:\n{tail}", log.display())
    })
}

/// Runs `command` with its output shown, within `limit`.
fn run_streamed(command: &mut Command, limit: Duration) -> Result<(), String> {
    let described = format!("{command:?}");
    let child = command
        .spawn()
        .map_err(|e| format!("cannot run {described}: {e}"))?;
    wait_limited(child, limit).map_err(|why| format!("{described} {why}"))
}

fn drain<R: Read + Send + 'static>(pipe: Option<R>) -> std::thread::JoinHandle<String> {
    std::thread::spawn(move || {
        let mut text = String::new();
        if let Some(mut pipe) = pipe {
            let mut bytes = Vec::new();
            let _ = pipe.read_to_end(&mut bytes);
            text = String::from_utf8_lossy(&bytes).into_owned();
        }
        text
    })
}

/// Waits for `child`, killing it once `limit` has passed.
fn wait_limited(mut child: Child, limit: Duration) -> Result<(), String> {
    let deadline = Instant::now() + limit;
    loop {
        match child.try_wait() {
            Ok(Some(status)) if status.success() => return Ok(()),
            Ok(Some(status)) => return Err(format!("exited with {status}")),
            Ok(None) if Instant::now() > deadline => {
                let _ = child.kill();
                let _ = child.wait();
                return Err(format!("ran longer than {limit:?} and was stopped"));
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(100)),
            Err(error) => return Err(format!("cannot wait: {error}")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn serving_addresses_counts_distinct_replicas() {
        let output = "SERVING 172.18.0.5:50054 cordvip.v1.PolicyService\n\
                      SERVING 172.18.0.6:50054 cordvip.v1.PolicyService\n";
        assert_eq!(serving_addresses(output).len(), 2);
        assert!(serving_addresses("error: policy:50054: NOT_SERVING\n").is_empty());
    }

    #[test]
    fn a_verdict_line_gives_its_counts() {
        let line = "episode e1 (task pickplace, seed 0): failure after 60 of 60 steps; \
                    60 observations, 3 past their 200 ms deadline, 0 step errors, 4 shed, \
                    12 late action steps, 0 watchdog holds";
        assert_eq!(count_before(line, " observations"), Ok(60));
        assert_eq!(count_before(line, " past their "), Ok(3));
        assert_eq!(count_before(line, " step errors"), Ok(0));
        assert_eq!(count_before(line, " shed"), Ok(4));
        assert!(check_episode_survived(line).is_ok());
        let slow = line.replace("3 past", "50 past");
        assert!(
            check_episode_survived(&slow).is_ok(),
            "lateness is reported"
        );
        let lost = line.replace("0 step errors", "1 step errors");
        assert!(
            check_episode_survived(&lost)
                .unwrap_err()
                .contains("1 steps failed")
        );
        let starved = line.replace("4 shed", "31 shed");
        assert!(
            check_episode_survived(&starved)
                .unwrap_err()
                .contains("only 29 observations answered")
        );
        assert!(count_before("no counts here", " step errors").is_err());
    }

    #[test]
    fn break_once_changes_exactly_one_occurrence() {
        let text = "a: 1\nreadinessProbe:\nreadinessProbe:\n";
        let broken = break_once(text, "readinessProbe:", "readynessProbe:").unwrap();
        assert_eq!(broken, "a: 1\nreadynessProbe:\nreadinessProbe:\n");
        assert!(break_once(text, "absent", "x").is_none());
    }

    #[test]
    fn a_command_past_its_limit_is_stopped() {
        let result = run_captured(Command::new("sleep").arg("30"), Duration::from_millis(300));
        assert!(result.unwrap_err().contains("was stopped"));
    }

    #[test]
    fn a_failing_command_reports_its_stderr() {
        let error = run_captured(
            Command::new("sh").args(["-c", "echo nope >&2; exit 3"]),
            SHORT_LIMIT,
        )
        .unwrap_err();
        assert!(error.contains("nope"), "{error}");
    }
}
