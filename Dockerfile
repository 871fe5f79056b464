# syntax=docker/dockerfile:1
# Multi-stage build: compile in the Rust image, run from a slim Debian with only the binary,
# the default settings and the bundled sample (for the first-start bootstrap).
FROM rust:1.89-slim-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked --bin mocapdb

FROM debian:bookworm-slim
# /backups: where the backup job's `mocapdb fetch-backup` writes (deploy/compose.yaml); a new
# named volume mounted there takes the folder's owner, so the service's user can write it.
RUN useradd --system --uid 10001 --home-dir /app --shell /usr/sbin/nologin mocapdb \
    && mkdir -p /data /backups && chown 10001 /data /backups
WORKDIR /app
COPY --from=build /src/target/release/mocapdb /usr/local/bin/mocapdb
COPY data/sample ./data/sample
# In a container the service must listen on all interfaces; it then refuses to start without a
# token: run with -e MOCAPDB__AUTH__TOKENS=<secret> (or set MOCAPDB__SERVER__ALLOW_PUBLIC_WITHOUT_TOKEN=true).
ENV MOCAPDB__SERVER__BIND=0.0.0.0:8080 \
    MOCAPDB__STORE__PATH=/data/store \
    MOCAPDB__MODEL__PATH=/data/model.bin \
    MOCAPDB__LOG__FORMAT=json
VOLUME ["/data"]
EXPOSE 8080
USER 10001
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
    CMD ["mocapdb", "healthcheck", "--addr", "127.0.0.1:8080"]
ENTRYPOINT ["mocapdb"]
CMD ["serve"]
