# The maskgrasp grasp service: onnxruntime + FastAPI, the serving extras only (no torch),
# with the shipped model in models/default. Build and run:
#   docker build -t maskgrasp . && docker run -p 8000:8000 maskgrasp
# Offline (podman, local base image, wheelhouse): scripts/container.sh build && ... run
FROM python:3.11-slim AS builder
# 1 = install from ./wheelhouse (made on the host by scripts/container.sh) without an index.
ARG WHEELHOUSE=0
ENV PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1
WORKDIR /src
COPY . /src
# pyproject names README.md; a checkout without one still builds.
RUN test -f README.md || echo "# maskgrasp" > README.md
RUN python3 -m venv /opt/venv \
    && if [ "$WHEELHOUSE" = "1" ]; then \
         /opt/venv/bin/pip install --no-index --find-links /src/wheelhouse "setuptools>=68" wheel \
         && /opt/venv/bin/pip install --no-index --find-links /src/wheelhouse --no-build-isolation ".[serve]"; \
       else \
         /opt/venv/bin/pip install ".[serve]"; \
       fi \
    && /opt/venv/bin/pip uninstall -y pip setuptools wheel \
    && ! /opt/venv/bin/python -c "import torch" 2>/dev/null

FROM python:3.11-slim
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    MASKGRASP_HOST=0.0.0.0 \
    MASKGRASP_PORT=8000 \
    MASKGRASP_MODEL_DIR=/app/models/default
RUN useradd --system --uid 10001 --home-dir /app --shell /usr/sbin/nologin maskgrasp
COPY --from=builder /opt/venv /opt/venv
COPY --chown=root:root models/default /app/models/default
WORKDIR /app
USER maskgrasp
EXPOSE 8000
HEALTHCHECK --interval=15s --timeout=3s --start-period=20s --retries=3 \
    CMD ["python3", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=2)"]
CMD ["maskgrasp-serve", "--host", "0.0.0.0", "--port", "8000"]
