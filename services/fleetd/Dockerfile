# fleetd's container image (used by docker-compose.yml). Build from the repository root:
#   docker build -f services/fleetd/Dockerfile -t sustain/fleetd .
FROM rust:1.85-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release -p fleetd

FROM debian:bookworm-slim
RUN apt-get update && apt-get install -y --no-install-recommends ca-certificates curl && rm -rf /var/lib/apt/lists/*
COPY --from=build /src/target/release/fleetd /usr/local/bin/fleetd
USER nobody
ENV BIND=0.0.0.0:8080 LOG_FORMAT=json
EXPOSE 8080
ENTRYPOINT ["/usr/local/bin/fleetd"]
CMD ["serve"]
