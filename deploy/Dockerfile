# syntax=docker/dockerfile:1
# graspd, CPU build. Build from the repository root:
#   docker build -f deploy/Dockerfile -t graspd:0.1.0 .
# (deploy/Dockerfile.dockerignore keeps target/ and .git out of the context.)

# ---- builder: compile the release binary against the committed Cargo.lock ----
FROM rust:1.95-slim-bookworm AS builder
WORKDIR /src
# protox compiles the .proto files in pure Rust: no protoc, no system packages.
COPY . .
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/src/target \
    cargo build --release --locked --bin graspd \
    && install -D -m 0755 target/release/graspd /out/graspd

# ---- runtime: glibc + bash only; the binary is self-contained ----
FROM debian:bookworm-slim AS runtime
RUN groupadd --system --gid 10001 graspd \
    && useradd --system --uid 10001 --gid graspd --home-dir /var/lib/graspd \
       --create-home --shell /usr/sbin/nologin graspd \
    && mkdir -p /etc/graspd /var/lib/graspd/cameras /var/lib/graspd/weights \
    && chown -R graspd:graspd /var/lib/graspd
COPY --from=builder /out/graspd /usr/local/bin/graspd
COPY config/graspd.toml /etc/graspd/graspd.toml
# Camera profiles live in a writable directory: the camera API persists edits there.
COPY --chown=graspd:graspd config/cameras/ /var/lib/graspd/cameras/
# The shipped config binds loopback; in a container both ports must face out,
# which graspd refuses without TLS or tokens unless told the network is trusted
# (docs/security.md: set GRASPD_SECURITY_TLS_CERT/_TLS_KEY/_TOKENS_FILE instead).
ENV GRASPD_SERVER_HTTP_ADDR=0.0.0.0:8080 \
    GRASPD_SERVER_GRPC_ADDR=0.0.0.0:50051 \
    GRASPD_SECURITY_INSECURE=true \
    GRASPD_CAMERAS_DIR=/var/lib/graspd/cameras \
    GRASPD_LOGGING_FORMAT=json
# Numeric, so Kubernetes runAsNonRoot can verify it without /etc/passwd.
USER 10001:10001
WORKDIR /var/lib/graspd
EXPOSE 8080 50051
# No curl in the slim image: a plain HTTP/1.0 GET over bash's /dev/tcp. /healthz
# is liveness only (never queued behind inference), so this cannot flap under load.
HEALTHCHECK --interval=15s --timeout=3s --start-period=60s --retries=3 \
    CMD ["/bin/bash", "-c", "exec 3<>/dev/tcp/127.0.0.1/8080 && printf 'GET /healthz HTTP/1.0\\r\\nHost: localhost\\r\\n\\r\\n' >&3 && head -n1 <&3 | grep -q ' 200 '"]
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/graspd"]
CMD ["serve", "--config", "/etc/graspd/graspd.toml"]
