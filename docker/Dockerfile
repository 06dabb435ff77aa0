# facecast server image. Two stages: the builder runs the same `make install` that CI runs
# (Python venv from requirements.lock + `npm ci` for the web page), the runtime stage copies
# the result onto a slim base and runs as an unprivileged user.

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
USER facecast
ENV PATH=/app/.venv/bin:$PATH \
    FACECAST_HOST=0.0.0.0 \
    FACECAST_PORT=8765 \
    FACECAST_CACHE_DIR=/app/.facecast-cache
EXPOSE 8765
HEALTHCHECK --interval=10s --timeout=3s --start-period=20s --retries=3 \
  CMD python -c "import urllib.request,sys; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8765/healthz', timeout=2).status == 200 else 1)"
ENTRYPOINT ["facecast"]
CMD ["serve"]
