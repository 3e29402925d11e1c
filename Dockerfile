# The maskgrasp grasp service: onnxruntime + FastAPI, the serving extras only (no torch, no Ray),
# with the shipped model in models/default. Build and run (README "Run it with Docker"):
#   docker build -t maskgrasp . && docker run -p 8000:8000 maskgrasp
# GPU image (onnxruntime's CUDA build; MASKGRASP_PROVIDERS=cuda, run with --gpus all):
#   docker build --build-arg ONNXRUNTIME=onnxruntime-gpu -t maskgrasp:gpu .
# Cluster mode (Ray Serve, python -m service.cluster; the image of deploy/rayservice.yaml):
#   docker build --target cluster -t maskgrasp:cluster .
# Offline (podman, local base image, wheelhouse): scripts/container.sh build [cluster]
FROM python:3.11-slim AS venv
# 1 = install from ./wheelhouse (made on the host by scripts/container.sh) without an index.
ARG WHEELHOUSE=0
ENV PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1
WORKDIR /src
COPY . /src
# pyproject names README.md; a checkout without one still builds.
RUN test -f README.md || echo "# maskgrasp" > README.md
# pip_install ARGS...: from the wheelhouse or the index, the same way in every stage below.
RUN printf '%s\n' '#!/bin/sh' 'set -e' \
      'if [ "$WHEELHOUSE" = "1" ]; then' \
      '  exec /opt/venv/bin/pip install --no-index --find-links /src/wheelhouse --no-build-isolation "$@"' \
      'fi' \
      'exec /opt/venv/bin/pip install "$@"' > /usr/local/bin/pip_install \
    && chmod +x /usr/local/bin/pip_install \
    && python3 -m venv /opt/venv \
    && WHEELHOUSE=$WHEELHOUSE pip_install "setuptools>=68" wheel

FROM venv AS builder
ARG WHEELHOUSE=0
# onnxruntime (CPU) or onnxruntime-gpu (CUDA); the same version as the [serve] pin.
ARG ONNXRUNTIME=onnxruntime
RUN WHEELHOUSE=$WHEELHOUSE pip_install ".[serve]" \
    && if [ "$ONNXRUNTIME" != "onnxruntime" ]; then \
         version="$(/opt/venv/bin/python -c 'import importlib.metadata as m; print(m.version("onnxruntime"))')" \
         && /opt/venv/bin/pip uninstall -y onnxruntime \
         && WHEELHOUSE=$WHEELHOUSE pip_install "$ONNXRUNTIME==$version"; \
       fi \
    && /opt/venv/bin/pip uninstall -y pip setuptools wheel \
    && ! /opt/venv/bin/python -c "import torch" 2>/dev/null \
    && ! /opt/venv/bin/python -c "import ray" 2>/dev/null

FROM venv AS cluster-builder
ARG WHEELHOUSE=0
RUN WHEELHOUSE=$WHEELHOUSE pip_install ".[serve,cluster]" \
    && /opt/venv/bin/pip uninstall -y setuptools wheel \
    && ! /opt/venv/bin/python -c "import torch" 2>/dev/null

FROM python:3.11-slim AS runtime-base
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    MASKGRASP_HOST=0.0.0.0 \
    MASKGRASP_PORT=8000 \
    MASKGRASP_MODEL_DIR=/app/models/default
RUN useradd --system --uid 10001 --home-dir /app --shell /usr/sbin/nologin maskgrasp
COPY --chown=root:root models/default /app/models/default
WORKDIR /app
EXPOSE 8000
HEALTHCHECK --interval=15s --timeout=3s --start-period=20s --retries=3 \
    CMD ["python3", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=2)"]

# Ray Serve: a Ray head in the container (or KubeRay's ray start) and N engine replicas.
# Ray writes its session files under /tmp and the home folder, so they must be writable.
FROM runtime-base AS cluster
# KubeRay's default pod probes run `bash -c "wget ... | grep success"`.
RUN apt-get update && apt-get install -y --no-install-recommends wget \
    && rm -rf /var/lib/apt/lists/*
COPY --from=cluster-builder /opt/venv /opt/venv
RUN mkdir -p /app/.ray && chown maskgrasp /app /app/.ray
USER maskgrasp
CMD ["python3", "-m", "service.cluster", "--host", "0.0.0.0", "--port", "8000", "--replicas", "2"]

# The default target (last): one process, uvicorn, MASKGRASP_WORKERS for more.
FROM runtime-base
COPY --from=builder /opt/venv /opt/venv
USER maskgrasp
CMD ["maskgrasp-serve", "--host", "0.0.0.0", "--port", "8000"]
