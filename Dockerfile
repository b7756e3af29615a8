# driftlab service image.
#   docker build -t driftlab .
#   docker run -p 8080:8080 -v driftlab-data:/data -e DRIFTLAB_API_TOKEN=<a long secret> driftlab
# It listens on 0.0.0.0:8080 and, because that is not loopback, refuses to start without
# DRIFTLAB_API_TOKEN (or DRIFTLAB_ALLOW_UNAUTHENTICATED=true). Data lives in the /data volume.

FROM rust:1.95-slim-bookworm AS builder
WORKDIR /src
# SQLite is compiled from the copy bundled with sqlx (gcc and libc6-dev are in the image).
COPY . .
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/src/target \
    cargo build --release --locked --bin driftlab \
    && cp target/release/driftlab /usr/local/bin/driftlab

FROM debian:bookworm-slim
RUN groupadd --system --gid 10001 driftlab \
    && useradd --system --uid 10001 --gid driftlab --home-dir /data --no-create-home \
       --shell /usr/sbin/nologin driftlab \
    && mkdir -p /data \
    && chown driftlab:driftlab /data
COPY --from=builder /usr/local/bin/driftlab /usr/local/bin/driftlab
# The CA bundle of the build image, for an object store over HTTPS (--object-store-url).
COPY --from=builder /etc/ssl/certs/ca-certificates.crt /etc/ssl/certs/ca-certificates.crt
ENV DRIFTLAB_HOST=0.0.0.0 \
    DRIFTLAB_PORT=8080 \
    DRIFTLAB_DATA_DIR=/data
USER driftlab:driftlab
WORKDIR /data
VOLUME ["/data"]
EXPOSE 8080
# The probe is the binary itself (no curl in the image): GET /healthz on the configured port.
HEALTHCHECK --interval=30s --timeout=5s --start-period=10s --retries=3 \
    CMD ["driftlab", "serve", "--probe"]
ENTRYPOINT ["driftlab"]
CMD ["serve"]
