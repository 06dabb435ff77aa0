# Two facecast nodes behind nginx, sharing sessions through Redis, with a replayer as source.
#   export FACECAST_SOURCE_TOKEN=... FACECAST_ADMIN_TOKEN=...   (8+ characters each)
#   docker compose -f docker/compose.yaml up --build
#   open http://localhost:8080/?session=live   (the replayer's session; any node serves it)
# Tokens come from the environment, never from this file.
# HTTPS (browsers allow the webcam only on https:// pages or localhost): terminate TLS in the
# proxy with a real certificate (docker/nginx.conf says how), publish 443 instead of 8080, and
# give the nodes FACECAST_ALLOWED_ORIGINS=https://<your name> (they see http behind the proxy).
# `facecast serve --tls-cert/--tls-key` or `--tls-self-signed` is for one server on a LAN.
name: facecast

x-build: &build
  context: ..
  dockerfile: docker/Dockerfile

services:
  redis:
    image: redis:7-alpine
    # Sessions are live state: nothing to persist.
    command: ["redis-server", "--save", "", "--appendonly", "no"]
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 2s
      retries: 5

  node-a: &node
    build: *build
    image: facecast:local
    command: ["serve", "--host", "0.0.0.0", "--port", "8765", "--redis", "redis://redis:6379/0"]
    environment:
      FACECAST_SOURCE_TOKEN: ${FACECAST_SOURCE_TOKEN:?set a source token}
      FACECAST_ADMIN_TOKEN: ${FACECAST_ADMIN_TOKEN:?set an admin token}
      FACECAST_NODE_ID: node-a
      # Every connection reaches a node from the proxy's one address: no per-address cap.
      FACECAST_MAX_CONNECTIONS_PER_HOST: "0"
    depends_on:
      redis:
        condition: service_healthy
    expose:
      - "8765"

  node-b:
    <<: *node
    environment:
      FACECAST_SOURCE_TOKEN: ${FACECAST_SOURCE_TOKEN:?set a source token}
      FACECAST_ADMIN_TOKEN: ${FACECAST_ADMIN_TOKEN:?set an admin token}
      FACECAST_NODE_ID: node-b
      FACECAST_MAX_CONNECTIONS_PER_HOST: "0"

  proxy:
    image: nginx:1.27-alpine
    volumes:
      - ./nginx.conf:/etc/nginx/nginx.conf:ro
    ports:
      - "8080:8080"
    depends_on:
      node-a:
        condition: service_healthy
      node-b:
        condition: service_healthy

  replayer:
    build: *build
    image: facecast:local
    # Through the proxy like any client: if its node goes away it reconnects to the other.
    command:
      - "replay"
      - "/app/docker/animation.fap"
      - "--url"
      - "ws://proxy:8080"
      - "--session"
      - "live"
      - "--loop"
      - "--token"
      - "${FACECAST_SOURCE_TOKEN:?set a source token}"
    depends_on:
      - proxy
    restart: on-failure
