# Dexlab across containers: the official zenoh router, our services, N worker replicas.
#   docker compose up --scale worker=8        (or edit deploy.replicas)
# Containers do not carry multicast: every service connects to the router explicitly.
version: "3.9"   # docker-compose v1 needs it for deploy/profiles; Compose v2 ignores it

x-dexlab: &dexlab
  build: .
  image: dexlab:0.1.0
  restart: unless-stopped
  depends_on: [router]
  volumes:
    - dexlab-data:/data

services:
  router:
    image: eclipse/zenoh:1.10.2   # matches eclipse-zenoh==1.10.2 in pyproject.toml
    restart: unless-stopped
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    ports:
      - "7447:7447"

  orchestrator:
    <<: *dexlab
    command: ["orchestrator", "--connect", "tcp/router:7447", "--data", "/data"]

  store:
    <<: *dexlab
    command: ["store", "--connect", "tcp/router:7447", "--data", "/data"]

  recorder:
    <<: *dexlab
    command: ["recorder", "--connect", "tcp/router:7447", "--data", "/data"]

  worker:
    <<: *dexlab
    command: ["worker", "--connect", "tcp/router:7447"]
    volumes: []
    deploy:
      replicas: 4

volumes:
  dexlab-data:
