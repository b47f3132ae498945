# pelican across machines (README, "Deployment across machines"): one PostgreSQL as the shared
# run store and work queue, `pelican worker` replicas that claim evaluation items and answer
# interactive calls, and stateless `pelican serve` coordinators in front of them.
#
#   docker compose -f deploy/compose.yaml up --scale worker=3
#
# The image is any image with the `pelican` binary, the model folders under /models and the
# robot registry under /robots (build it from this repository: `cargo build --release -p
# pelican-cli`). Workers must see the same model files as the coordinators (a worker only claims
# items of runs started with its models' hashes) and the same dataset paths (the suite root).
services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: pelican
      POSTGRES_PASSWORD: pelican
      POSTGRES_DB: pelican
    volumes: [pgdata:/var/lib/postgresql/data]

  worker:
    image: pelican:latest
    command: >
      pelican worker --addr 0.0.0.0:50051 --lease 30s
      --models /models/demo --robots /robots --suite-root /data
    environment:
      PELICAN_STORE: postgres://pelican:pelican@postgres:5432/pelican
    volumes: [/srv/pelican/data:/data:ro]
    depends_on: [postgres]

  coordinator:
    image: pelican:latest
    # Interactive calls go to the workers; `worker` resolves to every replica's address, so list
    # them (or run one coordinator per worker set; in Kubernetes, a headless Service's DNS).
    command: >
      pelican serve --addr 0.0.0.0:50051
      --models /models/demo --robots /robots --suite-root /data
      --workers pelican-worker-1:50051,pelican-worker-2:50051,pelican-worker-3:50051
    environment:
      PELICAN_STORE: postgres://pelican:pelican@postgres:5432/pelican
    ports: ["50051:50051"]
    volumes: [/srv/pelican/data:/data:ro]
    depends_on: [postgres, worker]

volumes:
  pgdata: {}
