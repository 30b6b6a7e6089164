# One image, one binary: `cordvip serve <service>` runs any part of the stack.
# Base images are ordinary Debian ones; on a Docker host without a registry,
# build them locally first (see deploy/README.md).
ARG RUST_IMAGE=rust:1.95-bookworm
ARG RUNTIME_IMAGE=debian:bookworm-slim

FROM ${RUST_IMAGE} AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked -p cordvip \
 && install -D target/release/cordvip /out/cordvip

FROM ${RUNTIME_IMAGE}
COPY --from=build /out/cordvip /usr/local/bin/cordvip
USER 65534:65534
ENTRYPOINT ["/usr/local/bin/cordvip"]
CMD ["serve", "pointcloud", "--listen", "0.0.0.0:50051"]
