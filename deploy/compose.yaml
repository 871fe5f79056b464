# mocapdb under Docker Compose, one service with its data on a named volume.
#
#   cp deploy/mocapdb.env.example deploy/mocapdb.env   # then put a long random token in it
#   docker compose -f deploy/compose.yaml up -d --build
#   docker compose -f deploy/compose.yaml --profile backup run --rm backup   # one backup now
#
# Checked in CI by scripts/check-deploy.py (the compose-spec parser plus the keys below).
name: mocapdb

services:
  mocapdb:
    build:
      context: ..
      dockerfile: Dockerfile
    image: mocapdb:latest
    restart: unless-stopped
    # The token (MOCAPDB__AUTH__TOKENS) comes from this file, never from this one: the public
    # bind (0.0.0.0, the Dockerfile's) refuses to start without it.
    env_file:
      - mocapdb.env
    environment:
      # Names clients use besides IP addresses and localhost (else 421): the backup service
      # below calls it as http://mocapdb:8080.
      MOCAPDB__SERVER__ALLOWED_HOSTS: "mocapdb"
      # Memory, as in deploy/kubernetes/statefulset.yaml (the arithmetic is there): 4 heavy
      # requests of 256 MiB each under the 2 GiB limit below.
      MOCAPDB__SERVER__MAX_HEAVY_REQUESTS: "4"
      MOCAPDB__SERVER__MAX_REQUEST_MEMORY_BYTES: "268435456"
      MOCAPDB__LOG__FORMAT: "json"
    ports:
      - "8080:8080"
    volumes:
      - mocapdb-data:/data
    read_only: true
    cap_drop:
      - ALL
    security_opt:
      - no-new-privileges:true
    mem_limit: 2g
    cpus: 2.0
    # SIGTERM: idle connections close at once, requests in flight get server.shutdown_grace_secs
    # (10 s); the rest is sled's flush.
    stop_grace_period: 30s
    healthcheck:
      test: ["CMD", "mocapdb", "healthcheck", "--addr", "127.0.0.1:8080"]
      interval: 30s
      timeout: 5s
      retries: 3
      # A first start trains the models on the bundled sample before it listens (seconds
      # here; minutes on a slow disk).
      start_period: 120s

  # `docker compose --profile backup run --rm backup`: `mocapdb fetch-backup` takes GET
  # /v1/backup with the first token into the mocapdb-backups volume as mocapdb-<UTC time>.tar
  # (a .part until the archive is checked as `mocapdb verify-backup` checks it), keeping the
  # newest 14. Run it from cron or a systemd timer on the host.
  backup:
    profiles: ["backup"]
    image: mocapdb:latest
    env_file:
      - mocapdb.env
    volumes:
      - mocapdb-backups:/backups
    read_only: true
    cap_drop:
      - ALL
    security_opt:
      - no-new-privileges:true
    depends_on:
      mocapdb:
        condition: service_healthy
    command: ["fetch-backup", "--url", "http://mocapdb:8080", "--dir", "/backups", "--keep", "14"]
    # The image's HEALTHCHECK probes a service this one-off container does not run.
    healthcheck:
      disable: true

volumes:
  mocapdb-data:
  mocapdb-backups:
