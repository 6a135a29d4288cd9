# MDSSB scaled out: PostgreSQL, the schema migrated once, the API (with the embedded
# Zenoh router for live sessions) and separate job workers, all on one database.
#
#   MDSSB_TOKENS=admin:...,researcher:...,student:... docker-compose up -d
#   docker-compose --profile dask up -d      # also a Dask cluster (see below)
#
# docs/operations.md says what this file assumes and how to back up and upgrade.

x-mdssb: &mdssb
  build: .
  image: mdssb:local
  # Job processes are spawned children of `mdssb worker`; an init as PID 1 reaps them
  # and hands SIGTERM on, so a stopping worker can give its running jobs back.
  init: true
  environment: &mdssb-env
    # One URL for every MDSSB process: the jobs table is the queue they share.
    MDSSB_DATABASE_URL: postgresql+psycopg://mdssb:${POSTGRES_PASSWORD:-mdssb}@postgres:5432/mdssb
    MDSSB_DATA_DIR: /data
  volumes:
    - mdssb-data:/data

x-dask: &dask
  build:
    context: .
    args:
      EXTRAS: service,postgres,dask
  image: mdssb-dask:local
  profiles: ["dask"]
  init: true
  restart: unless-stopped

services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: mdssb
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-mdssb}
      POSTGRES_DB: mdssb
    volumes:
      - pg-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "mdssb", "-d", "mdssb"]
      interval: 5s
      timeout: 5s
      retries: 12
    restart: unless-stopped

  # The schema is brought up to date once, before anything that uses it starts; the
  # service and the workers would otherwise race an upgrade against running jobs.
  migrate:
    <<: *mdssb
    command: ["mdssb", "migrate"]
    depends_on:
      postgres:
        condition: service_healthy
    restart: "no"

  service:
    <<: *mdssb
    # --workers 0: the API runs no jobs of its own; the `worker` replicas run them all.
    command: ["mdssb", "serve", "--host", "0.0.0.0", "--port", "8000", "--workers", "0",
              "--zenoh-listen", "tcp/0.0.0.0:7447"]
    environment:
      <<: *mdssb-env
      # Beyond loopback the service refuses to start without tokens; so does this file.
      MDSSB_TOKENS: ${MDSSB_TOKENS:?set MDSSB_TOKENS to role:token pairs (admin, researcher, student)}
      MDSSB_ZENOH_MODE: router
      # Two processes label the live sessions (docs/live.md, Labelling processes): this
      # one on 7447, the one it starts on 7448. More need one more published port each.
      MDSSB_LIVE_PROCESSES: "2"
    ports:
      - "${MDSSB_PUBLISHED_PORT:-8000}:8000"
      - "${MDSSB_PUBLISHED_ZENOH_PORT:-7447}:7447"
      - "7448:7448"
    depends_on:
      postgres:
        condition: service_healthy
      migrate:
        condition: service_completed_successfully
    healthcheck:
      # python:3.11-slim has no curl; urlopen raises on 503 (still starting).
      test: ["CMD", "python", "-c",
             "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=3)"]
      interval: 10s
      timeout: 5s
      retries: 6
      start_period: 20s
    stop_grace_period: 30s
    restart: unless-stopped

  worker:
    <<: *mdssb
    command: ["mdssb", "worker"]
    environment:
      <<: *mdssb-env
      # Job processes per replica; each replica claims jobs until its slots are full.
      MDSSB_WORKERS: ${MDSSB_WORKER_SLOTS:-2}
    deploy:
      replicas: 2
    depends_on:
      postgres:
        condition: service_healthy
      migrate:
        condition: service_completed_successfully
    # A stopping worker ends its job processes and puts their jobs back in the queue
    # (the attempt is not counted); give it the time to do so before SIGKILL.
    stop_grace_period: 30s
    restart: unless-stopped

  # The Dask profile: a scheduler, two workers, and a dispatcher that claims jobs from
  # the table and runs them on the cluster (MDSSB_EXECUTOR). The `worker` replicas keep
  # claiming too; `--scale worker=0` sends every job to Dask. Dask workers read the
  # samples from PostgreSQL themselves, so they need the database as much as the rest.
  dask-dispatcher:
    <<: *dask
    command: ["mdssb", "worker"]
    environment:
      <<: *mdssb-env
      MDSSB_EXECUTOR: tcp://dask-scheduler:8786
      # Jobs on the cluster at a time; each fans out over every Dask worker.
      MDSSB_WORKERS: ${MDSSB_DASK_JOBS:-2}
    depends_on:
      migrate:
        condition: service_completed_successfully
      dask-scheduler:
        condition: service_started
    stop_grace_period: 30s

  dask-scheduler:
    <<: *dask
    command: ["dask", "scheduler", "--port", "8786", "--dashboard-address", ":8787"]
    ports:
      - "${DASK_DASHBOARD_PORT:-8787}:8787"

  dask-worker:
    <<: *dask
    # The preload imports the job code when the worker starts, not in its first job.
    command: ["dask", "worker", "tcp://dask-scheduler:8786", "--nthreads", "1",
              "--preload", "service.jobs.dask_executor"]
    deploy:
      replicas: 2
    depends_on:
      - dask-scheduler

volumes:
  pg-data:
  mdssb-data:
