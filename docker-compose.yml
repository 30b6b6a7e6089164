# The CordViP stack as containers. Today it holds the point-cloud service;
# the gateway, encoder, policy and pose-tracking services join it as they
# land. Ports bind to loopback on the host.
services:
  pointcloud:
    build:
      context: .
      dockerfile: deploy/docker/Dockerfile
    image: cordvip:latest
    command: ["serve", "pointcloud", "--listen", "0.0.0.0:50051"]
    ports:
      - "127.0.0.1:50051:50051"
