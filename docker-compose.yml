# The CordViP stack as containers: one image (deploy/docker/Dockerfile) that
# runs every part, one container per service, two policy replicas behind
# the name `policy`, the gateway in front of them, a trace viewer, the
# simulated cell (deploy/docker/sim.Dockerfile) and the edge agent driving
# it through the gateway. `docker compose up` builds the images on first
# use.
#
# The model bundle is mounted read-only from CORDVIP_BUNDLE_DIR (default:
# the small PickPlace bundle shipped in assets/bundles/pickplace-small).
# Services listen on 0.0.0.0 inside the compose network only; the host sees
# the gateway (the policy API), the point-cloud service and the trace
# viewer's UI, all on loopback.
# deploy/README.md: running without an image registry, scaling, API keys.

x-cordvip: &cordvip
  build:
    context: .
    dockerfile: deploy/docker/Dockerfile
  image: cordvip:latest
  restart: unless-stopped
  init: true
  environment: &cordvip-env
    CORDVIP_LOG: info
    # Spans go to the trace viewer (OTLP/gRPC); read by the telemetry layer.
    OTEL_EXPORTER_OTLP_ENDPOINT: http://traces:4317

services:
  pointcloud:
    <<: *cordvip
    command: ["serve", "pointcloud", "--listen", "0.0.0.0:50051"]
    environment:
      <<: *cordvip-env
      OTEL_SERVICE_NAME: cordvip-pointcloud
    # Published for the offline tools and dataset builders
    # (`cordvip-sim make-bundle --pointcloud`); clients of the policy use
    # the gateway.
    ports:
      - "127.0.0.1:${CORDVIP_POINTCLOUD_PORT:-50051}:50051"
    healthcheck:
      test: ["CMD", "cordvip", "health", "--addr", "127.0.0.1:50051",
             "--service", "cordvip.v1.PointCloudService"]
      interval: 5s
      timeout: 6s
      retries: 3
      start_period: 30s

  encoder:
    <<: *cordvip
    command: ["serve", "encoder", "--listen", "0.0.0.0:50053", "--bundle", "/bundle"]
    environment:
      <<: *cordvip-env
      OTEL_SERVICE_NAME: cordvip-encoder
    volumes:
      - "${CORDVIP_BUNDLE_DIR:-./assets/bundles/pickplace-small}:/bundle:ro"
    healthcheck:
      test: ["CMD", "cordvip", "health", "--addr", "127.0.0.1:50053",
             "--service", "cordvip.v1.EncoderService"]
      interval: 5s
      timeout: 6s
      retries: 3
      # SERVING only after the bundle loaded and a warm-up ran.
      start_period: 120s

  policy:
    <<: *cordvip
    command: ["serve", "policy", "--listen", "0.0.0.0:50054", "--bundle", "/bundle"]
    environment:
      <<: *cordvip-env
      OTEL_SERVICE_NAME: cordvip-policy
    volumes:
      - "${CORDVIP_BUNDLE_DIR:-./assets/bundles/pickplace-small}:/bundle:ro"
    # Replicas share the name `policy`, which resolves to all of them; scale
    # with `docker compose up --scale policy=N` (hence no container_name and
    # no published port here).
    deploy:
      replicas: 2
    healthcheck:
      test: ["CMD", "cordvip", "health", "--addr", "127.0.0.1:50054",
             "--service", "cordvip.v1.PolicyService"]
      interval: 5s
      timeout: 6s
      retries: 3
      start_period: 120s

  pose-tracker:
    <<: *cordvip
    command: ["serve", "pose-tracker", "--listen", "0.0.0.0:50052"]
    environment:
      <<: *cordvip-env
      OTEL_SERVICE_NAME: cordvip-pose-tracker
    healthcheck:
      test: ["CMD", "cordvip", "health", "--addr", "127.0.0.1:50052",
             "--service", "cordvip.v1.PoseTrackerService"]
      interval: 5s
      timeout: 6s
      retries: 3
      start_period: 30s

  gateway:
    <<: *cordvip
    # Without API keys the gateway refuses a non-loopback address unless
    # told; its port is published on the host's loopback only. Set
    # CORDVIP_API_KEYS (comma-separated) and drop the flag to require keys.
    command: ["serve", "gateway", "--listen", "0.0.0.0:50050", "--allow-unauthenticated"]
    environment:
      <<: *cordvip-env
      OTEL_SERVICE_NAME: cordvip-gateway
      # Names resolve to every replica and are re-resolved while running,
      # so `--scale policy=N` is picked up without a restart.
      CORDVIP_GATEWAY_POINTCLOUD: pointcloud:50051
      CORDVIP_GATEWAY_ENCODER: encoder:50053
      CORDVIP_GATEWAY_POLICY: policy:50054
      CORDVIP_GATEWAY_POSE_TRACKER: pose-tracker:50052
      CORDVIP_GATEWAY_API_KEYS: ${CORDVIP_API_KEYS:-}
      # The shipped bundle's split of its 1024 object points.
      CORDVIP_GATEWAY_OBJECT_POINTS: ${CORDVIP_OBJECT_POINTS:-bowl=200}
    ports:
      - "127.0.0.1:${CORDVIP_GATEWAY_PORT:-50050}:50050"
    depends_on:
      pointcloud: { condition: service_healthy }
      encoder: { condition: service_healthy }
      policy: { condition: service_healthy }
      pose-tracker: { condition: service_healthy }
    healthcheck:
      test: ["CMD", "cordvip", "health", "--addr", "127.0.0.1:50050",
             "--service", "cordvip.v1.Gateway"]
      interval: 5s
      timeout: 6s
      retries: 3
      # SERVING once the encoder and every policy answer for one model.
      start_period: 120s

  sim:
    build:
      context: .
      dockerfile: deploy/docker/sim.Dockerfile
    image: cordvip-sim:latest
    restart: unless-stopped
    init: true
    command: ["cordvip-sim", "serve", "--listen", "0.0.0.0:50060"]
    healthcheck:
      test: ["CMD", "python", "-c",
             "import grpc; grpc.channel_ready_future(grpc.insecure_channel('127.0.0.1:50060')).result(timeout=5)"]
      interval: 5s
      timeout: 6s
      retries: 3
      start_period: 60s

  # The robot-edge agent on the simulated cell: the same control loop,
  # safety and session code it runs on the real UR5 + LEAP, through the
  # gateway. It runs CORDVIP_EDGE_EPISODES episodes (seeds 0, 1, …), logs
  # each verdict and exits.
  edge:
    <<: *cordvip
    restart: "no"
    command: ["edge", "--drivers", "sim"]
    environment:
      <<: *cordvip-env
      OTEL_SERVICE_NAME: cordvip-edge
      CORDVIP_EDGE_GATEWAY: http://gateway:50050
      CORDVIP_EDGE_SIM: http://sim:50060
      CORDVIP_EDGE_SIM_TASK: ${CORDVIP_EDGE_SIM_TASK:-pickplace}
      CORDVIP_EDGE_EPISODES: ${CORDVIP_EDGE_EPISODES:-20}
      # Empty: each task's own step budget (the paper's).
      CORDVIP_EDGE_MAX_STEPS: ${CORDVIP_EDGE_MAX_STEPS:-}
      # ground-truth: the cell's object poses with every observation;
      # tracked: with the first only, then the pose tracker follows the
      # objects in the rendered depth (it loses a carried object today:
      # BENCHMARKS.md).
      CORDVIP_EDGE_SIM_POSES: ${CORDVIP_EDGE_SIM_POSES:-ground-truth}
      # The first steps through a cold stack take longer than a period.
      CORDVIP_EDGE_CONNECT_TIMEOUT_MS: "10000"
    depends_on:
      gateway: { condition: service_healthy }
      sim: { condition: service_healthy }
      # Spans sent before the viewer listens are dropped: without this the
      # episode can be over, and none of its steps recorded, before it
      # starts.
      traces: { condition: service_healthy }

  traces:
    build:
      context: deploy/docker
      dockerfile: traces.Dockerfile
    image: cordvip-traces:latest
    restart: unless-stopped
    # The UI (and OTLP over HTTP at /v1/traces) on loopback; OTLP over gRPC
    # (4317) stays inside the compose network.
    ports:
      - "127.0.0.1:${CORDVIP_TRACES_UI_PORT:-6006}:6006"
    volumes:
      - traces:/data
    healthcheck:
      test: ["CMD", "python", "-c",
             "import urllib.request; urllib.request.urlopen('http://127.0.0.1:6006/healthz', timeout=5)"]
      interval: 5s
      timeout: 6s
      retries: 3
      # Phoenix sets up its database before it listens: over a minute on
      # a busy 2-core machine.
      start_period: 120s

volumes:
  traces:
