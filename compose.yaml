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

  # One orchestrator and one recorder by default; with DEXLAB_SHARDS=2, DEXLAB_RECORDERS=2 and
  # `--profile sharded`, two of each: orchestrator shards own the jobs whose ids hash to them
  # (each its own SQLite file in /data), recorder shards write the recordings of theirs:
  #   DEXLAB_SHARDS=2 DEXLAB_RECORDERS=2 docker compose --profile sharded up
  orchestrator:
    <<: *dexlab
    command: ["orchestrator", "--connect", "tcp/router:7447", "--data", "/data",
              "--shard", "0/${DEXLAB_SHARDS:-1}"]

  orchestrator-1:
    <<: *dexlab
    profiles: [sharded]
    command: ["orchestrator", "--connect", "tcp/router:7447", "--data", "/data",
              "--shard", "1/${DEXLAB_SHARDS:-2}"]

  store:
    <<: *dexlab
    command: ["store", "--connect", "tcp/router:7447", "--data", "/data"]

  recorder:
    <<: *dexlab
    command: ["recorder", "--connect", "tcp/router:7447", "--data", "/data",
              "--shard", "0/${DEXLAB_RECORDERS:-1}"]

  recorder-1:
    <<: *dexlab
    profiles: [sharded]
    command: ["recorder", "--connect", "tcp/router:7447", "--data", "/data",
              "--shard", "1/${DEXLAB_RECORDERS:-2}"]

  # The web dashboard (`dexlab dashboard`) on http://127.0.0.1:8080/: it listens on every
  # interface inside its container, and the port is published on the host's loopback only.
  dashboard:
    <<: *dexlab
    command: ["dashboard", "--connect", "tcp/router:7447", "--data", "/data",
              "--listen", "0.0.0.0:8080"]
    volumes: [dexlab-data:/data:ro]
    ports:
      - "127.0.0.1:8080:8080"

  worker:
    <<: *dexlab
    command: ["worker", "--connect", "tcp/router:7447"]
    volumes: []
    deploy:
      replicas: 4

  # The secure profile (docs/secure.md): TLS on the router, a password per role, ACL rules.
  #   docker compose --profile secure up secure-init router-secure orchestrator-secure \
  #     store-secure recorder-secure worker-secure dashboard-secure
  # secure-init writes the CA, certificates and role configs into the dexlab-secure volume
  # once (`dexlab secure init`); clients outside use client.json5 and ca.pem from it.
  secure-init:
    <<: *dexlab
    profiles: [secure]
    restart: "no"
    depends_on: []
    entrypoint: ["sh", "-c", "test -f /secure/router.json5 || dexlab secure init /secure --host router-secure --host localhost --host 127.0.0.1"]
    volumes:
      - dexlab-secure:/secure

  router-secure:
    image: eclipse/zenoh:1.10.2
    profiles: [secure]
    restart: unless-stopped
    depends_on: [secure-init]
    command: ["-c", "/secure/router.json5", "--listen", "tls/0.0.0.0:7447"]
    volumes:
      - dexlab-secure:/secure:ro
    ports:
      - "7448:7447"

  orchestrator-secure:
    <<: *dexlab
    profiles: [secure]
    depends_on: [router-secure]
    command: ["orchestrator", "--connect", "tls/router-secure:7447", "--data", "/data",
              "--config", "/secure/orchestrator.json5"]
    volumes: [dexlab-secure-data:/data, dexlab-secure:/secure:ro]

  store-secure:
    <<: *dexlab
    profiles: [secure]
    depends_on: [router-secure]
    command: ["store", "--connect", "tls/router-secure:7447", "--data", "/data",
              "--config", "/secure/store.json5"]
    volumes: [dexlab-secure-data:/data, dexlab-secure:/secure:ro]

  recorder-secure:
    <<: *dexlab
    profiles: [secure]
    depends_on: [router-secure]
    command: ["recorder", "--connect", "tls/router-secure:7447", "--data", "/data",
              "--config", "/secure/recorder.json5"]
    volumes: [dexlab-secure-data:/data, dexlab-secure:/secure:ro]

  # The dashboard on host port 8081, behind HTTP basic auth: the user:password is
  # dashboard-auth.txt in the dexlab-secure volume; its zenoh identity may only read and cancel.
  dashboard-secure:
    <<: *dexlab
    profiles: [secure]
    depends_on: [router-secure]
    command: ["dashboard", "--connect", "tls/router-secure:7447", "--data", "/data",
              "--config", "/secure/dashboard.json5", "--listen", "0.0.0.0:8080"]
    volumes: [dexlab-secure-data:/data:ro, dexlab-secure:/secure:ro]
    ports:
      - "8081:8080"

  worker-secure:
    <<: *dexlab
    profiles: [secure]
    depends_on: [router-secure]
    command: ["worker", "--connect", "tls/router-secure:7447", "--config", "/secure/worker.json5"]
    volumes: [dexlab-secure:/secure:ro]
    deploy:
      replicas: 4

volumes:
  dexlab-data:
  dexlab-secure:
  dexlab-secure-data:
