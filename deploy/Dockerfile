# syntax=docker/dockerfile:1
# Multi-stage build of the clearance service (build context: the repository root).
#   docker build -f deploy/Dockerfile --build-arg CLEARANCE_COMMIT=$(git rev-parse --short HEAD) \
#     -t clearance:0.1.0 .
#   docker run -p 8080:8080 -v clearance-data:/var/lib/clearance \
#     -e CLEARANCE_API_TOKEN_FILE=/run/secrets/token -v "$PWD/token:/run/secrets/token:ro" \
#     clearance:0.1.0
# The image listens on 0.0.0.0 and so needs a token: CLEARANCE_API_TOKEN_FILE (a mounted
# secret) or CLEARANCE_API_TOKEN; without one the server refuses to start (pass
# --allow-unauthenticated, or CLEARANCE_ALLOW_UNAUTHENTICATED=true, to run open on purpose).
# deploy/Dockerfile.dockerignore keeps target/ and .git out of the context, so the commit
# reaches /metrics (clearance_build_info) only through the build argument.

FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
# The default build runs on any x86-64 CPU; the hot loops pick AVX2 or AVX-512 at run time.
ARG CLEARANCE_COMMIT=""
ENV CLEARANCE_COMMIT=${CLEARANCE_COMMIT}
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/src/target \
    cargo build --release --locked --bin clearance \
    && cp target/release/clearance /usr/local/bin/clearance \
    && strip /usr/local/bin/clearance

FROM debian:bookworm-slim
RUN apt-get update && apt-get install -y --no-install-recommends ca-certificates curl \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --system --uid 10001 --home-dir /var/lib/clearance clearance \
    && mkdir -p /var/lib/clearance && chown clearance /var/lib/clearance
COPY --from=build /usr/local/bin/clearance /usr/local/bin/clearance
USER clearance
VOLUME ["/var/lib/clearance"]
EXPOSE 8080
STOPSIGNAL SIGTERM
HEALTHCHECK --interval=10s --timeout=3s --start-period=60s \
    CMD curl -fsS http://127.0.0.1:8080/healthz || exit 1
ENTRYPOINT ["/usr/local/bin/clearance"]
CMD ["serve", "--listen", "0.0.0.0:8080", "--data-dir", "/var/lib/clearance", "--log-format", "json"]
