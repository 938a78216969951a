# obik on docker compose: a Zenoh router and the four services, clients of it with multicast off.
#   docker compose up -d --build        then   curl localhost:8000/readyz
# Settings are environment variables (README, "Run with docker compose"). The image is built from
# docker/Dockerfile on OBIK_BASE_IMAGE (python:3.11-slim-bookworm; a local base where no registry is reachable).
# compose.test.yaml overrides this for tests and CI: host networking, 127.0.0.1 only, the Python router.
# The bus is secured (shared/access.py): the one-shot service bus-setup writes a password per service and the
# router's user dictionary and access control into the volume "bus" (kept across runs); every service joins as
# its own user, and only the structure service may publish on obik/model, only the api and the operator
# (`docker compose run --rm bus-setup cat /data/bus/operator.password`) may start runs on obik/sim/control.
# Two mechanisms (README, "Mechanisms"): the UR5, the default one (its keys obik/model, ...; routes /v1/...), and
# the zoo's planar 2R arm, "planar2r" (keys obik/planar2r/...; routes /v1/mechanisms/planar2r/...), each learned by
# its own sim, tracker and structure services, both served by the one api. Another mechanism is three more such
# services with its *_MECHANISM set, and its name in API_MECHANISMS.

x-obik: &obik
  image: ${OBIK_IMAGE:-obik:latest}
  build:
    context: .
    dockerfile: docker/Dockerfile
    args:
      BASE_IMAGE: ${OBIK_BASE_IMAGE:-python:3.11-slim-bookworm}
  restart: unless-stopped
  depends_on:
    router:
      condition: service_started
    bus-setup:
      condition: service_completed_successfully

x-bus: &bus
  OBIK_ZENOH_MODE: client
  OBIK_ZENOH_CONNECT: '["tcp/router:7447"]'
  OBIK_ZENOH_MULTICAST: "false"

x-presence: &presence
  interval: 5s
  timeout: 5s
  retries: 12

services:
  bus-setup:
    image: ${OBIK_IMAGE:-obik:latest}
    build:
      context: .
      dockerfile: docker/Dockerfile
      args:
        BASE_IMAGE: ${OBIK_BASE_IMAGE:-python:3.11-slim-bookworm}
    command: ["obik", "bus", "setup", "/data/bus"]
    volumes:
      - bus:/data/bus

  router:
    image: ${OBIK_ROUTER_IMAGE:-eclipse/zenoh:1.10.2}  # the same Zenoh version as eclipse-zenoh in pyproject.toml
    command: ["-c", "/data/bus/router.json5", "--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    restart: unless-stopped
    volumes:
      - bus:/data/bus:ro
    depends_on:
      bus-setup:
        condition: service_completed_successfully

  sim:
    <<: *obik
    command: ["python", "-m", "services.sim"]
    environment:
      <<: *bus
      OBIK_ZENOH_USER: sim
      OBIK_ZENOH_PASSWORD_FILE: /data/bus/sim.password
      SIM_WIDTH: ${SIM_WIDTH:-640}
      SIM_HEIGHT: ${SIM_HEIGHT:-480}
      SIM_DATASET_ROOT: /data/datasets
      SIM_FPS: ${SIM_FPS:-30}
      SIM_LIVE: ${SIM_LIVE:-false}  # true: live frame sets on obik/sim/live, joint commands on obik/sim/command
      SIM_LIVE_TRAJECTORY: ${SIM_LIVE_TRAJECTORY:-}
    volumes:
      - datasets:/data/datasets  # recorded datasets to replay (LearnRequest.dataset, relative to it)
      - bus:/data/bus:ro
    healthcheck:
      <<: *presence
      test: ["CMD", "obik", "ping", "sim"]

  tracker:
    <<: *obik
    command: ["python", "-m", "services.tracker"]
    environment:
      <<: *bus
      OBIK_ZENOH_USER: tracker
      OBIK_ZENOH_PASSWORD_FILE: /data/bus/tracker.password
      TRACKER_BACKEND: ${TRACKER_BACKEND:-klt}
      TRACKER_WORK_DIR: /data/datasets/runs
    volumes:
      - datasets:/data/datasets
      - bus:/data/bus:ro
    healthcheck:
      <<: *presence
      test: ["CMD", "obik", "ping", "tracker"]

  structure:
    <<: *obik
    command: ["python", "-m", "services.structure"]
    environment:
      <<: *bus
      OBIK_ZENOH_USER: structure
      OBIK_ZENOH_PASSWORD_FILE: /data/bus/structure.password
      STRUCTURE_MODEL_DIR: /data/models/structure
      STRUCTURE_CLUSTERING: ${STRUCTURE_CLUSTERING:-quasi-clique}
    volumes:
      - models:/data/models
      - bus:/data/bus:ro
    healthcheck:
      <<: *presence
      test: ["CMD", "obik", "ping", "structure"]

  # the second mechanism: the same services on its keys (the same bus users: the access control is per key, the
  # same for every mechanism's), with directories of their own
  sim-planar2r:
    <<: *obik
    command: ["python", "-m", "services.sim"]
    environment:
      <<: *bus
      OBIK_ZENOH_USER: sim
      OBIK_ZENOH_PASSWORD_FILE: /data/bus/sim.password
      SIM_MECHANISM: planar2r
      SIM_MJCF: /opt/obik/lib/python3.11/site-packages/services/sim/assets/zoo/planar2r.xml  # the image's zoo
      SIM_WIDTH: ${PLANAR2R_SIM_WIDTH:-640}
      SIM_HEIGHT: ${PLANAR2R_SIM_HEIGHT:-480}
      SIM_DATASET_ROOT: /data/datasets/planar2r
      SIM_FPS: ${SIM_FPS:-30}
    volumes:
      - datasets:/data/datasets
      - bus:/data/bus:ro
    healthcheck:
      <<: *presence
      test: ["CMD", "obik", "ping", "--mechanism", "planar2r", "sim"]

  tracker-planar2r:
    <<: *obik
    command: ["python", "-m", "services.tracker"]
    environment:
      <<: *bus
      OBIK_ZENOH_USER: tracker
      OBIK_ZENOH_PASSWORD_FILE: /data/bus/tracker.password
      TRACKER_MECHANISM: planar2r
      TRACKER_BACKEND: ${TRACKER_BACKEND:-klt}
      TRACKER_WORK_DIR: /data/datasets/planar2r/runs
    volumes:
      - datasets:/data/datasets
      - bus:/data/bus:ro
    healthcheck:
      <<: *presence
      test: ["CMD", "obik", "ping", "--mechanism", "planar2r", "tracker"]

  structure-planar2r:
    <<: *obik
    command: ["python", "-m", "services.structure"]
    environment:
      <<: *bus
      OBIK_ZENOH_USER: structure
      OBIK_ZENOH_PASSWORD_FILE: /data/bus/structure.password
      STRUCTURE_MECHANISM: planar2r
      STRUCTURE_MODEL_DIR: /data/models/structure-planar2r
      STRUCTURE_CLUSTERING: ${STRUCTURE_CLUSTERING:-quasi-clique}
    volumes:
      - models:/data/models
      - bus:/data/bus:ro
    healthcheck:
      <<: *presence
      test: ["CMD", "obik", "ping", "--mechanism", "planar2r", "structure"]

  # two estimate workers (README, "Estimate workers"): the api sends them its image sets, each stream to one of
  # them, a stopped one's share to the other; more are more such services, each with its own API_WORKER_ID and
  # model directory. Their models come from the structure services, as the api's do.
  estimator-1:
    <<: *obik
    command: ["python", "-m", "services.api.worker"]
    environment: &estimator
      <<: *bus
      OBIK_ZENOH_USER: api  # the api's estimating half: its bus user
      OBIK_ZENOH_PASSWORD_FILE: /data/bus/api.password
      API_WORKER_ID: "1"
      API_MODEL_DIR: /data/models/estimator-1
      API_MECHANISMS: '["ur5", "planar2r"]'  # as the api's
    volumes:
      - models:/data/models
      - bus:/data/bus:ro
    healthcheck:
      <<: *presence
      test: ["CMD", "obik", "ping", "estimator-1"]

  estimator-2:
    <<: *obik
    command: ["python", "-m", "services.api.worker"]
    environment:
      <<: *estimator
      API_WORKER_ID: "2"
      API_MODEL_DIR: /data/models/estimator-2
    volumes:
      - models:/data/models
      - bus:/data/bus:ro
    healthcheck:
      <<: *presence
      test: ["CMD", "obik", "ping", "estimator-2"]

  api:
    <<: *obik
    command: ["python", "-m", "services.api"]
    environment:
      <<: *bus
      OBIK_ZENOH_USER: api
      OBIK_ZENOH_PASSWORD_FILE: /data/bus/api.password
      API_HOST: 0.0.0.0
      API_PORT: "8000"
      API_MODEL_DIR: /data/models/api
      API_API_KEY: ${API_API_KEY:-}
      API_MECHANISMS: '["ur5", "planar2r"]'  # the first the default one (the un-prefixed routes and keys)
      API_ESTIMATE_WORKERS: ${API_ESTIMATE_WORKERS:-bus}  # image sets to the estimators ("here": in the api)
    ports:
      - "${API_PUBLISH:-127.0.0.1:8000}:8000"
    volumes:
      - models:/data/models
      - bus:/data/bus:ro
    depends_on:
      router:
        condition: service_started
      bus-setup:
        condition: service_completed_successfully
      structure:
        condition: service_healthy
      structure-planar2r:
        condition: service_healthy
    healthcheck:
      interval: 5s
      timeout: 3s
      retries: 12
      test: ["CMD-SHELL", "python -c \"import urllib.request; urllib.request.urlopen('http://127.0.0.1:$${API_PORT}/healthz', timeout=2)\""]

volumes:
  models:
  datasets:
  bus:
