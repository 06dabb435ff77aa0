# facecast server image. Two stages: the builder runs the same `make install` that CI runs
# (.ci/run -> `make test`, whose first prerequisite is `install`: a venv from requirements.lock
# plus `npm ci` for the web page's packages); the runtime stage copies the result onto a slim
# base of the same Python (the venv's interpreter path stays valid) and runs unprivileged.
#
# Build from the repository root:  docker build -f docker/Dockerfile -t facecast .
# (docker/Dockerfile.dockerignore keeps .venv, node_modules and caches out of the context.)

FROM python:3.11-slim-bookworm AS builder
RUN apt-get update \
 && apt-get install -y --no-install-recommends make nodejs npm gcc \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /app
COPY pyproject.toml requirements.lock Makefile README.md ./
COPY client/web/package.json client/web/package-lock.json client/web/
COPY protocol protocol
COPY server server
COPY client client
RUN make install PYTHON=python3

FROM python:3.11-slim-bookworm AS runtime
RUN useradd --create-home --uid 10001 facecast
WORKDIR /app
COPY --from=builder --chown=facecast:facecast /app /app
COPY --chown=facecast:facecast docker/animation.fap docker/animation.fap
USER facecast
ENV PATH=/app/.venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    FACECAST_HOST=0.0.0.0 \
    FACECAST_PORT=8765 \
    FACECAST_CACHE_DIR=/app/.facecast-cache
EXPOSE 8765
# The first start computes the demo face's weights (cached afterwards): allow a minute.
HEALTHCHECK --interval=10s --timeout=3s --start-period=60s --retries=3 \
  CMD python -c "import urllib.request,sys; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8765/healthz', timeout=2).status == 200 else 1)"
ENTRYPOINT ["facecast"]
CMD ["serve"]
