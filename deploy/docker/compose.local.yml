# An override for engines that can reach no registry, where the official eclipse/zenoh
# router image cannot be pulled (as on the machine `make compose-test` runs on):
#
#   docker-compose -f docker-compose.yml -f deploy/docker/compose.local.yml up
#
# The router is the project's own (`foam-router` in the project image) with the same
# mounted configuration (deploy/zenoh/router.json5: listen on tcp/0.0.0.0:7447); the
# project image has no REST plugin, so its healthcheck asks the port instead. Everything
# else is docker-compose.yml as users get it. Users with a registry need none of this.

services:
  zenoh:
    image: foam:sim
    command: ["foam-router", "--zenoh-config", "/etc/zenoh/router.json5"]
    init: true
    stop_signal: SIGTERM
    healthcheck:
      test: ["CMD", "python3", "-c",
             "import socket; socket.create_connection(('127.0.0.1', 7447), 2).close()"]
      interval: 2s
      timeout: 3s
      retries: 10
      start_period: 2s
