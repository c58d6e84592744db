# Mutual TLS and access control across the hosts (deploy/zenoh/router.json5, service.json5): on top of
# compose.yaml (and deploy/compose.live.yaml), every service joins the router over TLS with its own
# certificate, whose CN is its identity in the router's access control. From the repository root:
#
#   OCC4M_ZENOH_CERTS=/path/to/certs docker-compose -f compose.yaml -f deploy/compose.live.yaml \
#       -f deploy/zenoh/compose.secure.yaml up -d
#
# OCC4M_ZENOH_CERTS holds ca.pem, router.key / router.pem (subjectAltName DNS:router, the name the services
# connect to, plus the host's name if clients outside the compose network connect too) and <identity>.key /
# <identity>.pem for perception, memory, planner, executor and robot (docs/services.md, "Zenoh across
# hosts"; deploy/zenoh/make-certs.sh makes them all). Each container sees only the CA and its own key pair, always at
# /etc/occ4m/zenoh/service.{key,pem}, so one service.json5 serves them all. The router's port then speaks
# TLS only: a client on the host (`occ4m run --join`, `occ4m watch`) needs a certificate too (operator or
# observer) and a copy of service.json5 naming it.
version: "3.8"

x-secure-fabric: &secure-fabric
  OCC4M_ZENOH_CONNECT: tls/router:7447
  OCC4M_ZENOH_CONFIG: /etc/occ4m/zenoh/service.json5

services:
  router:
    command: ["occ4m", "router", "--zenoh-config", "/etc/occ4m/zenoh/router.json5"]
    volumes:
      - ./deploy/zenoh/router.json5:/etc/occ4m/zenoh/router.json5:ro
      - ${OCC4M_ZENOH_CERTS:?set OCC4M_ZENOH_CERTS}/ca.pem:/etc/occ4m/zenoh/ca.pem:ro
      - ${OCC4M_ZENOH_CERTS}/router.key:/etc/occ4m/zenoh/router.key:ro
      - ${OCC4M_ZENOH_CERTS}/router.pem:/etc/occ4m/zenoh/router.pem:ro

  memory:
    environment: *secure-fabric
    volumes:
      - ./deploy/zenoh/service.json5:/etc/occ4m/zenoh/service.json5:ro
      - ${OCC4M_ZENOH_CERTS}/ca.pem:/etc/occ4m/zenoh/ca.pem:ro
      - ${OCC4M_ZENOH_CERTS}/memory.key:/etc/occ4m/zenoh/service.key:ro
      - ${OCC4M_ZENOH_CERTS}/memory.pem:/etc/occ4m/zenoh/service.pem:ro

  perception:
    environment: *secure-fabric
    volumes:
      - ./deploy/zenoh/service.json5:/etc/occ4m/zenoh/service.json5:ro
      - ${OCC4M_ZENOH_CERTS}/ca.pem:/etc/occ4m/zenoh/ca.pem:ro
      - ${OCC4M_ZENOH_CERTS}/perception.key:/etc/occ4m/zenoh/service.key:ro
      - ${OCC4M_ZENOH_CERTS}/perception.pem:/etc/occ4m/zenoh/service.pem:ro

  planner:
    environment: *secure-fabric
    volumes:
      - ./deploy/zenoh/service.json5:/etc/occ4m/zenoh/service.json5:ro
      - ${OCC4M_ZENOH_CERTS}/ca.pem:/etc/occ4m/zenoh/ca.pem:ro
      - ${OCC4M_ZENOH_CERTS}/planner.key:/etc/occ4m/zenoh/service.key:ro
      - ${OCC4M_ZENOH_CERTS}/planner.pem:/etc/occ4m/zenoh/service.pem:ro

  executor:
    environment: *secure-fabric
    volumes:
      - ./deploy/zenoh/service.json5:/etc/occ4m/zenoh/service.json5:ro
      - ${OCC4M_ZENOH_CERTS}/ca.pem:/etc/occ4m/zenoh/ca.pem:ro
      - ${OCC4M_ZENOH_CERTS}/executor.key:/etc/occ4m/zenoh/service.key:ro
      - ${OCC4M_ZENOH_CERTS}/executor.pem:/etc/occ4m/zenoh/service.pem:ro

  sim:
    environment: *secure-fabric
    volumes:
      - ./deploy/zenoh/service.json5:/etc/occ4m/zenoh/service.json5:ro
      - ${OCC4M_ZENOH_CERTS}/ca.pem:/etc/occ4m/zenoh/ca.pem:ro
      - ${OCC4M_ZENOH_CERTS}/robot.key:/etc/occ4m/zenoh/service.key:ro
      - ${OCC4M_ZENOH_CERTS}/robot.pem:/etc/occ4m/zenoh/service.pem:ro
