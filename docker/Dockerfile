# facecast server image. Two stages: the builder fetches the web page's npm packages
# (`make wheel`: the pinned package-lock.json) and builds facecast's wheel, which carries the
# page; the runtime stage installs that wheel with its server and client extras only, pinned
# by requirements.lock as a constraints file, so no test or lint tool reaches the image.
#
# Build from the repository root:  docker build -f docker/Dockerfile -t facecast .
# (docker/Dockerfile.dockerignore keeps .venv, node_modules and caches out of the context.)

FROM python:3.11-slim-bookworm AS builder
RUN apt-get update \
 && apt-get install -y --no-install-recommends make nodejs npm \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY pyproject.toml requirements.lock Makefile README.md ./
COPY client/web/package.json client/web/package-lock.json client/web/
COPY protocol protocol
COPY server server
COPY client client
RUN make wheel PYTHON=python3

FROM python:3.11-slim-bookworm AS runtime
RUN useradd --create-home --uid 10001 facecast
COPY --from=builder /src/dist /tmp/dist
COPY requirements.lock /tmp/requirements.lock
RUN python -m venv /opt/facecast \
 && /opt/facecast/bin/pip install --no-cache-dir --constraint /tmp/requirements.lock \
      "$(ls /tmp/dist/facecast-*.whl)[server,client]" \
 && rm -rf /tmp/dist /tmp/requirements.lock
WORKDIR /app
COPY --chown=facecast:facecast docker/animation.fap docker/animation.fap
USER facecast
ENV PATH=/opt/facecast/bin:$PATH \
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
