# Override for tests and CI: every container on the host network, so all traffic stays on 127.0.0.1, and the
# Python router from the obik image where eclipse/zenoh cannot be pulled. Ports from OBIK_TEST_ZENOH_PORT and
# OBIK_TEST_API_PORT. Used as: docker-compose -f compose.yaml -f compose.test.yaml ...

x-bus: &bus
  OBIK_ZENOH_CONNECT: '["tcp/127.0.0.1:${OBIK_TEST_ZENOH_PORT:-17447}"]'

services:
  bus-setup:
    network_mode: host
  router:
    image: ${OBIK_IMAGE:-obik:latest}
    command: ["python", "-m", "shared.router"]
    network_mode: host
    environment:
      OBIK_ZENOH_LISTEN: '["tcp/127.0.0.1:${OBIK_TEST_ZENOH_PORT:-17447}"]'
      OBIK_ZENOH_MULTICAST: "false"
      OBIK_ZENOH_CONFIG: /data/bus/router.json5
      # for the healthcheck's client
      OBIK_ZENOH_CONNECT: '["tcp/127.0.0.1:${OBIK_TEST_ZENOH_PORT:-17447}"]'
      OBIK_ZENOH_USER: operator
      OBIK_ZENOH_PASSWORD_FILE: /data/bus/operator.password
    healthcheck:
      interval: 2s
      timeout: 5s
      retries: 15
      test: ["CMD", "obik", "ping", "router"]
  sim:
    network_mode: host
    environment: *bus
  tracker:
    network_mode: host
    environment: *bus
  structure:
    network_mode: host
    environment: *bus
  sim-planar2r:
    network_mode: host
    environment: *bus
  tracker-planar2r:
    network_mode: host
    environment: *bus
  structure-planar2r:
    network_mode: host
    environment: *bus
  estimator-1:
    network_mode: host
    environment: *bus
  estimator-2:
    network_mode: host
    environment: *bus
  api:
    network_mode: host
    environment:
      <<: *bus
      API_HOST: 127.0.0.1
      API_PORT: ${OBIK_TEST_API_PORT:-18000}
