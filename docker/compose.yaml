# Two facecast nodes behind nginx, sharing sessions through Redis, with a replayer as source.
# Start: docker compose -f docker/compose.yaml up --build ; open http://localhost:8080/
# Tokens come from the environment (FACECAST_SOURCE_TOKEN, FACECAST_ADMIN_TOKEN), never the file.
name: facecast

services:
  redis:
    image: redis:7-alpine
    command: ["redis-server", "--save", "", "--appendonly", "no"]
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 2s
      retries: 5

  node-a: &node
    build:
      context: ..
      dockerfile: docker/Dockerfile
    command: ["serve", "--host", "0.0.0.0", "--port", "8765", "--redis", "redis://redis:6379/0"]
    environment:
      FACECAST_SOURCE_TOKEN: ${FACECAST_SOURCE_TOKEN:?set a source token}
      FACECAST_ADMIN_TOKEN: ${FACECAST_ADMIN_TOKEN:?set an admin token}
      FACECAST_NODE_ID: node-a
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

  proxy:
    image: nginx:1.27-alpine
    volumes:
      - ./nginx.conf:/etc/nginx/nginx.conf:ro
    ports:
      - "8080:8080"
    depends_on:
      - node-a
      - node-b

  replayer:
    build:
      context: ..
      dockerfile: docker/Dockerfile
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
    volumes:
      - ./animation.fap:/app/docker/animation.fap:ro
    depends_on:
      - proxy
