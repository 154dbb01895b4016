# The containerized load test: a Zenoh router, two controller shards (vehicles `a-*` and
# `b-*`) and the fleet simulator's bench against both, with user/password authentication
# and access control on the router. From the repository root:
#
#   deploy/compose/make-secrets.sh
#   docker compose -f deploy/compose/docker-compose.yml up --build \
#       --abort-on-container-exit --exit-code-from fleet-sim
#
# deploy/README.md tells how to read the bench's JSON. The test suite runs no container
# engine; tests/tests/suite/deploy_manifests.rs checks every command, port, file and
# secret below against the real services.
#
# In this file a literal `$` is written `$$` (compose interpolates `$NAME`): the
# controllers receive `--vehicles 'a-$*'`.

name: crosswalk

services:
  zenoh-router:
    image: eclipse/zenoh:1.10.2
    # The image's entrypoint runs zenohd with these arguments.
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - type: bind
        source: ../zenoh/router.json5
        target: /etc/zenoh/router.json5
        read_only: true
    secrets:
      # The user/password dictionary (`transport.auth.usrpwd.dictionary_file`).
      - source: zenoh_users
        target: /run/secrets/zenoh-users
    ports:
      - "7447:7447"
    # A loss-based TCP congestion control in the container's own network namespace:
    # BBR keeps a capped link's rate for tens of seconds after the cap lifts, so
    # commands arrive stale (deploy/README.md). Reno, because a namespace may choose
    # only from the host's allowed list, and reno is always on it.
    sysctls:
      net.ipv4.tcp_congestion_control: reno
    restart: unless-stopped

  controller-a:
    build:
      context: ../..
      dockerfile: deploy/docker/controller.Dockerfile
    image: crosswalk/controller:0.1.0
    command:
      - serve
      - --vehicles
      - a-$$*
      - --instance-id
      - controller-a
      - --http
      - 0.0.0.0:8080
      - --data-dir
      - /var/lib/crosswalk
      - --log-format
      - json
      - --zenoh-user
      - controller
      - --zenoh-password-file
      - /run/secrets/zenoh-controller-password
      - --fleet-registry
      - /etc/crosswalk/fleet.toml
    environment:
      ZENOH_CONFIG: /etc/crosswalk/zenoh.json5
      RUST_LOG: info
    volumes:
      - type: bind
        source: ../zenoh/client.json5
        target: /etc/crosswalk/zenoh.json5
        read_only: true
      # Whose vehicles a gateway's batches may carry: the registry the router's access
      # control is made from.
      - type: bind
        source: ../zenoh/fleet.toml
        target: /etc/crosswalk/fleet.toml
        read_only: true
      - type: volume
        source: controller-a-data
        target: /var/lib/crosswalk
    secrets:
      - source: zenoh_controller_password
        target: /run/secrets/zenoh-controller-password
    # As the router's (above).
    sysctls:
      net.ipv4.tcp_congestion_control: reno
    ports:
      - "8081:8080"
    # Healthy means ready: on the bus with its configuration loaded (/readyz), which is
    # what the simulator waits for. The image's own check uses /healthz (liveness).
    healthcheck:
      test: ["CMD", "crosswalk-controller", "healthcheck", "--url", "http://127.0.0.1:8080/readyz"]
      interval: 5s
      timeout: 3s
      start_period: 10s
      retries: 6
    depends_on:
      zenoh-router:
        condition: service_started
    # A Zenoh client gives up if the router is not listening yet; start again.
    restart: on-failure

  controller-b:
    # The same build as controller-a: the second is a cache hit.
    build:
      context: ../..
      dockerfile: deploy/docker/controller.Dockerfile
    image: crosswalk/controller:0.1.0
    command:
      - serve
      - --vehicles
      - b-$$*
      - --instance-id
      - controller-b
      - --http
      - 0.0.0.0:8080
      - --data-dir
      - /var/lib/crosswalk
      - --log-format
      - json
      - --zenoh-user
      - controller
      - --zenoh-password-file
      - /run/secrets/zenoh-controller-password
      - --fleet-registry
      - /etc/crosswalk/fleet.toml
    environment:
      ZENOH_CONFIG: /etc/crosswalk/zenoh.json5
      RUST_LOG: info
    volumes:
      - type: bind
        source: ../zenoh/client.json5
        target: /etc/crosswalk/zenoh.json5
        read_only: true
      # Whose vehicles a gateway's batches may carry: the registry the router's access
      # control is made from.
      - type: bind
        source: ../zenoh/fleet.toml
        target: /etc/crosswalk/fleet.toml
        read_only: true
      - type: volume
        source: controller-b-data
        target: /var/lib/crosswalk
    secrets:
      - source: zenoh_controller_password
        target: /run/secrets/zenoh-controller-password
    # As the router's (above).
    sysctls:
      net.ipv4.tcp_congestion_control: reno
    ports:
      - "8082:8080"
    healthcheck:
      test: ["CMD", "crosswalk-controller", "healthcheck", "--url", "http://127.0.0.1:8080/readyz"]
      interval: 5s
      timeout: 3s
      start_period: 10s
      retries: 6
    depends_on:
      zenoh-router:
        condition: service_started
    restart: on-failure

  fleet-sim:
    build:
      context: ../..
      dockerfile: deploy/docker/fleet-sim.Dockerfile
    image: crosswalk/fleet-sim:0.1.0
    # 200 vehicles at 50 Hz for 60 s, half with ids `a-...` (controller-a), half `b-...`
    # (controller-b); the JSON report goes to stdout, progress lines to stderr.
    command:
      - bench
      - --vehicles
      - "200"
      - --rate-hz
      - "50"
      - --duration
      - "60"
      - --id-prefix
      - a-
      - --id-prefix
      - b-
      - --json
      - --zenoh-user
      - simulator
      - --zenoh-password-file
      - /run/secrets/zenoh-simulator-password
    environment:
      ZENOH_CONFIG: /etc/crosswalk/zenoh.json5
      RUST_LOG: warn
    volumes:
      - type: bind
        source: ../zenoh/client.json5
        target: /etc/crosswalk/zenoh.json5
        read_only: true
    secrets:
      - source: zenoh_simulator_password
        target: /run/secrets/zenoh-simulator-password
    depends_on:
      controller-a:
        condition: service_healthy
      controller-b:
        condition: service_healthy
    # A run to completion: its exit code is the test's.
    restart: "no"

volumes:
  controller-a-data:
  controller-b-data:

# Files that deploy/compose/make-secrets.sh writes; never committed (.gitignore).
secrets:
  zenoh_users:
    file: ./secrets/zenoh-users
  zenoh_controller_password:
    file: ./secrets/zenoh-controller-password
  zenoh_simulator_password:
    file: ./secrets/zenoh-simulator-password
