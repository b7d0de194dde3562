# Production stack: PostGIS, Redis, migrations, the API, Celery workers and one beat.
#   export ROADGRADE_OPERATOR_TOKENS=$(python -c 'import secrets; print(secrets.token_urlsafe(32))')
#   docker compose up -d --build
# Every setting is a ROADGRADE_* environment variable (docs/service.md). Put a DEM under
# ./dem and set ROADGRADE_DEM=/dem/<file or folder> to use it.
x-roadgrade-env: &roadgrade-env
  ROADGRADE_ENVIRONMENT: production
  ROADGRADE_DATABASE_URL: postgresql+psycopg://roadgrade:${POSTGRES_PASSWORD:-roadgrade}@postgis:5432/roadgrade
  ROADGRADE_REDIS_URL: redis://redis:6379/0
  ROADGRADE_OPERATOR_TOKENS: ${ROADGRADE_OPERATOR_TOKENS:?set ROADGRADE_OPERATOR_TOKENS (16+ characters each)}
  ROADGRADE_DEM: ${ROADGRADE_DEM:-}
  ROADGRADE_MIN_DEVICES: ${ROADGRADE_MIN_DEVICES:-3}
  ROADGRADE_TRIM_M: ${ROADGRADE_TRIM_M:-200}
  ROADGRADE_MAX_UPLOAD_BYTES: ${ROADGRADE_MAX_UPLOAD_BYTES:-67108864}
  ROADGRADE_MAX_DECOMPRESSED_BYTES: ${ROADGRADE_MAX_DECOMPRESSED_BYTES:-536870912}
  ROADGRADE_AGGREGATION_INTERVAL_S: ${ROADGRADE_AGGREGATION_INTERVAL_S:-60}
  ROADGRADE_SWEEP_INTERVAL_S: ${ROADGRADE_SWEEP_INTERVAL_S:-60}
  ROADGRADE_SWEEP_AGE_S: ${ROADGRADE_SWEEP_AGE_S:-300}
  ROADGRADE_TASK_TIME_LIMIT_S: ${ROADGRADE_TASK_TIME_LIMIT_S:-900}
  ROADGRADE_LOG_LEVEL: ${ROADGRADE_LOG_LEVEL:-INFO}

x-roadgrade-app: &roadgrade-app
  build: .
  image: roadgrade:latest
  restart: unless-stopped
  environment: *roadgrade-env
  volumes:
    - ./dem:/dem:ro
  depends_on:
    postgis:
      condition: service_healthy
    redis:
      condition: service_healthy
    migrate:
      condition: service_completed_successfully

services:
  postgis:
    image: postgis/postgis:15-3.4
    restart: unless-stopped
    environment:
      POSTGRES_USER: roadgrade
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-roadgrade}
      POSTGRES_DB: roadgrade
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U roadgrade -d roadgrade"]
      interval: 5s
      timeout: 3s
      retries: 20

  redis:
    image: redis:7-alpine
    restart: unless-stopped
    # AOF so that queued tasks survive a Redis restart (the sweeper covers what is lost anyway)
    command: ["redis-server", "--appendonly", "yes"]
    volumes:
      - redisdata:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 20

  # Runs the Alembic migrations once; api, worker and beat start only after it succeeded.
  migrate:
    build: .
    image: roadgrade:latest
    environment: *roadgrade-env
    command: ["roadgrade", "admin", "migrate"]
    depends_on:
      postgis:
        condition: service_healthy

  api:
    <<: *roadgrade-app
    ports:
      - "${ROADGRADE_PORT:-8000}:8000"
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8000/healthz"]
      interval: 10s
      timeout: 3s
      retries: 5

  worker:
    <<: *roadgrade-app
    command: ["celery", "-A", "workers.celery_app", "worker", "--loglevel=INFO",
              "--concurrency=${ROADGRADE_WORKER_CONCURRENCY:-2}"]
    deploy:
      replicas: ${ROADGRADE_WORKER_REPLICAS:-1}

  # Exactly one beat: the periodic aggregation of dirty segments and the sweeper.
  beat:
    <<: *roadgrade-app
    command: ["celery", "-A", "workers.celery_app", "beat", "--loglevel=INFO",
              "--schedule", "/tmp/celerybeat-schedule"]

volumes:
  pgdata:
  redisdata:
