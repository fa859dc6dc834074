# PermWeb as two services: the render server (forks the render workers, holds the volumes
# in shared memory) and the web tier (FastAPI/uvicorn).  They talk over the render server's
# Unix socket in a shared named volume, so the render server needs no network at all; the
# web tier uses the host's network and binds loopback only (http://127.0.0.1:8000), like
# `permweb serve` (Linux; on Docker Desktop enable host networking, or publish
# "127.0.0.1:8000:8000" and bind 0.0.0.0 inside the container instead).
#
#   docker compose up --build
#
# Same settings as everywhere else: PERMWEB_* environment variables (server/config.py).

x-image: &image
  image: permweb:local
  build:
    context: .
    dockerfile_inline: |
      FROM python:3.11-slim
      WORKDIR /app
      COPY pyproject.toml README.md ./
      COPY renderer renderer
      COPY server server
      COPY web web
      # the warm-up at build time fills numba's cache (renderer/_kernels/__pycache__)
      RUN pip install --no-cache-dir -e . \
       && python -c "import numpy as np; from renderer.volume import Volume; from server.worker import warm_up; a = np.zeros((4, 4, 4), np.uint8); a.flags.writeable = False; warm_up({'w': Volume(a)})"
  environment:
    PERMWEB_SOCKET: /run/permweb/render.sock
    PERMWEB_VOLUMES: mri_head
    # uploads: the web tier writes them here, the render server reads them from here
    PERMWEB_DATA_ROOT: /var/lib/permweb/volumes
  volumes:
    - render-socket:/run/permweb
    - volume-data:/var/lib/permweb

services:
  render-server:
    <<: *image
    command: ["permweb", "render-server", "--socket", "/run/permweb/render.sock"]
    network_mode: none
    shm_size: "512m"  # the volumes (uploads included) live in /dev/shm (Docker's default is 64 MB)
    healthcheck:
      # exit 0 once at least one worker has finished its JIT warm-up
      test: ["CMD", "permweb", "status", "--socket", "/run/permweb/render.sock"]
      interval: 5s
      timeout: 5s
      retries: 24
      start_period: 120s
    stop_grace_period: 15s

  web:
    <<: *image
    command: ["permweb", "web", "--host", "127.0.0.1", "--port", "8000", "--socket", "/run/permweb/render.sock"]
    network_mode: host
    depends_on:
      render-server:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/health', timeout=3)"]
      interval: 10s
      timeout: 5s
      retries: 6
      start_period: 10s

volumes:
  render-socket:
  volume-data:
