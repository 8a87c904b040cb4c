# fleetd beyond one machine (DESIGN.md "Beyond one machine"): PostgreSQL, two
# fleetd replicas that share nothing but the database, and an nginx proxy in
# front. `docker compose up --build`, then http://localhost:8080/healthz.
# The variables are those of services/fleetd/src/config.rs (docs/FLEETD.md).
# services/fleetd/tests/api/compose.rs checks this file.

x-fleetd: &fleetd
  build:
    context: .
    dockerfile: services/fleetd/Dockerfile
  image: sustain/fleetd:latest
  restart: unless-stopped
  depends_on:
    postgres:
      condition: service_healthy
  environment: &fleetd-env
    DATABASE_URL: postgres://fleetd:fleetd@postgres:5432/fleetd
    BIND: 0.0.0.0:8080
    PUBLIC_URL: http://localhost:8080
    LOG_FORMAT: json
    RESERVATION_TTL_S: "900"
    LOST_CONTACT_AFTER_S: "14400"
    LONG_POLL_MAX_S: "25"
    REQUEST_TIMEOUT_S: "30"
    # With two replicas, a token revoked through one stops working on the
    # other within this many seconds (at once on the one that revoked it).
    TOKEN_CACHE_TTL_S: "5"
  healthcheck:
    test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8080/readyz"]
    interval: 10s
    timeout: 3s
    retries: 5

services:
  postgres:
    image: postgres:16
    restart: unless-stopped
    environment:
      POSTGRES_USER: fleetd
      POSTGRES_PASSWORD: fleetd
      POSTGRES_DB: fleetd
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U fleetd -d fleetd"]
      interval: 5s
      timeout: 3s
      retries: 10

  fleetd-1:
    <<: *fleetd
    environment:
      <<: *fleetd-env

  fleetd-2:
    <<: *fleetd
    environment:
      <<: *fleetd-env

  proxy:
    image: nginx:1.27
    restart: unless-stopped
    depends_on:
      - fleetd-1
      - fleetd-2
    ports:
      - "8080:80"
    volumes:
      - ./services/fleetd/deploy/nginx.conf:/etc/nginx/conf.d/default.conf:ro

volumes:
  pgdata:
