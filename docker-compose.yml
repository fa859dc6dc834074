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
#
# Profile "dask": the same service rendering on a Dask cluster - a scheduler, two workers
# (each holds only its bricks of every volume) and a render server pointed at them
# (`--dask tcp://dask-scheduler:8786`), with its own web tier on http://127.0.0.1:8001:
#
#   docker compose --profile dask up --build web-dask
#
# The cluster lives on a private bridge network; nothing of it is published on the host.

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
      RUN pip install --no-cache-dir -e ".[dist]" \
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

  dask-scheduler:
    <<: *image
    profiles: ["dask"]
    command: ["dask", "scheduler", "--host", "0.0.0.0", "--port", "8786", "--no-dashboard"]
    networks: [dask]
    volumes: []
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 8786), 3)"]
      interval: 5s
      timeout: 5s
      retries: 12

  dask-worker-1: &dask-worker
    <<: *image
    profiles: ["dask"]
    # one thread per worker: the kernels' own numba threads use the cores
    command: ["dask", "worker", "tcp://dask-scheduler:8786", "--nthreads", "1", "--memory-limit", "4GiB", "--no-dashboard"]
    networks: [dask]
    volumes: []
    depends_on:
      dask-scheduler:
        condition: service_healthy

  dask-worker-2: *dask-worker

  render-server-dask:
    <<: *image
    profiles: ["dask"]
    command: ["permweb", "render-server", "--socket", "/run/permweb/render.sock", "--dask", "tcp://dask-scheduler:8786"]
    networks: [dask]
    volumes:
      - render-socket-dask:/run/permweb
      - volume-data:/var/lib/permweb
    shm_size: "512m"
    depends_on:
      dask-scheduler:
        condition: service_healthy
    healthcheck:
      # exit 0 once the cluster answers with at least one worker
      test: ["CMD", "permweb", "status", "--socket", "/run/permweb/render.sock"]
      interval: 5s
      timeout: 5s
      retries: 24
      start_period: 30s
    stop_grace_period: 15s

  web-dask:
    <<: *image
    profiles: ["dask"]
    command: ["permweb", "web", "--host", "127.0.0.1", "--port", "8001", "--socket", "/run/permweb/render.sock"]
    network_mode: host
    volumes:
      - render-socket-dask:/run/permweb
      - volume-data:/var/lib/permweb
    depends_on:
      render-server-dask:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8001/health', timeout=3)"]
      interval: 10s
      timeout: 5s
      retries: 6
      start_period: 10s

networks:
  dask:

volumes:
  render-socket:
  render-socket-dask:
  volume-data:
