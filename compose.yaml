# graspdb scaled out: PostgreSQL with pgvector, Redis, two API nodes and two worker nodes.
#   docker compose up --build        (then http://localhost:8000/docs)
# See docs/deployment.md. API nodes and workers scale apart:
#   docker compose up --scale api=3 --scale worker=4
x-graspdb: &graspdb
  build: .
  image: graspdb:latest
  environment: &env
    GRASPDB_DATABASE_URL: postgresql+psycopg://graspdb:graspdb@postgres:5432/graspdb
    GRASPDB_BROKER_URL: redis://redis:6379/0
    GRASPDB_MIGRATE_ON_START: "false"   # the one-shot `migrate` service owns the schema
    GRASPDB_SEED_DIR: ""                # and the seeding
    GRASPDB_ADAPT_TIMEOUT: "120"
    GRASPDB_VISIBILITY_TIMEOUT: "600"   # > adapt_timeout + cpu_timeout: a dead worker's job
    GRASPDB_TASK_RETRIES: "2"           #   returns to the queue after this, at most twice
  depends_on:
    migrate:
      condition: service_completed_successfully
    redis:
      condition: service_healthy
  restart: unless-stopped

services:
  postgres:
    image: pgvector/pgvector:pg16       # PostgreSQL with the pgvector extension
    environment:
      POSTGRES_USER: graspdb
      POSTGRES_PASSWORD: graspdb
      POSTGRES_DB: graspdb
    volumes: [pgdata:/var/lib/postgresql/data]
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U graspdb -d graspdb"]
      interval: 5s
      timeout: 3s
      retries: 20
    restart: unless-stopped

  redis:
    image: redis:7
    command: ["redis-server", "--appendonly", "yes"]  # queued jobs survive a Redis restart
    volumes: [redisdata:/data]
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 20
    restart: unless-stopped

  migrate:                              # schema to head (pgvector column + HNSW), then seed
    image: graspdb:latest
    build: .
    environment:
      GRASPDB_DATABASE_URL: postgresql+psycopg://graspdb:graspdb@postgres:5432/graspdb
    command: ["sh", "-c", "graspdb db upgrade && graspdb seed"]
    depends_on:
      postgres:
        condition: service_healthy
    restart: "no"

  api:
    <<: *graspdb
    command: ["graspdb", "serve", "--workers", "2"]
    ports: ["8000-8001:8000"]
    deploy:
      replicas: 2

  worker:
    <<: *graspdb
    command: ["graspdb", "worker", "--concurrency", "2"]
    stop_grace_period: 150s             # a warm shutdown lets the running jobs finish
    healthcheck:
      disable: true                     # no HTTP port on a worker
    deploy:
      replicas: 2

volumes:
  pgdata:
  redisdata:
