"""Settings of both tiers, from the environment (prefix ``PERMWEB_``) via pydantic-settings.

One class for the render server and the web tier, so that `permweb serve`, the two
docker-compose services and the tests agree on names and defaults:

  PERMWEB_HOST            web tier bind address (default 127.0.0.1)
  PERMWEB_PORT            web tier port (8000)
  PERMWEB_WORKERS         render workers (default: CPU count)
  PERMWEB_VOLUMES         volumes to load, JSON list or comma-separated (default: mri_head)
  PERMWEB_SOCKET          render server Unix socket path
  PERMWEB_RENDER_TCP      optional TCP loopback address of the render server, 127.0.0.1:PORT;
                          when set, the web tier uses it instead of the Unix socket
  PERMWEB_QUEUE_LENGTH    requests that may wait for a worker; beyond it: busy / 503
  PERMWEB_MAX_SIZE        largest image side the API accepts (<= 2048)
  PERMWEB_RENDER_TIMEOUT  seconds a worker may take for one job before it is killed
  PERMWEB_CLIENT_TIMEOUT  seconds the web tier waits for the render server's answer
  PERMWEB_NUMBA_THREADS   numba threads per job; 0 = adaptive (cores // busy workers)
  PERMWEB_RETRY_AFTER     minimum Retry-After seconds on 503
  PERMWEB_SPLIT           frames (default) | auto: cut a lone request into bricks across
                          the idle workers (see server/scheduler.py)
  PERMWEB_DATA_ROOT       where uploaded volumes are stored (default
                          $XDG_CACHE_HOME/permweb/volumes, i.e. ~/.cache/permweb/volumes); the
                          web tier writes there, the render server reads there, nothing else
  PERMWEB_MAX_UPLOAD_BYTES  largest upload (all files of one upload together; 413 past it), 1 GiB
  PERMWEB_MAX_VOXELS      largest volume a reader accepts (checked from the header), 512 Mi voxels
  PERMWEB_INGEST_TIMEOUT  seconds the render server's reader helper may take for one upload
  PERMWEB_CALIBRATION_FRAMES  timed frames per candidate setting in quality=auto calibration (3)
  PERMWEB_CALIBRATION_ANGLES  view angles per calibration, 1 or 2 (2)
  PERMWEB_CALIBRATION_TIMEOUT seconds a calibrating job may take before its worker is killed
  PERMWEB_DASK_SCHEDULER  tcp://HOST:8786: render on that Dask cluster instead of forked
                          workers (server/dask_backend.py); unset: Dask is never imported
  PERMWEB_DASK_REPLICAS   extra copies of each brick on the cluster (0 or 1)
  PERMWEB_DASK_MERGE      cluster (k-d tree of merge tasks on the workers) | client
  PERMWEB_DASK_CONNECT_TIMEOUT  seconds to reach the Dask scheduler before answering 503
  PERMWEB_EVENT_LOOP      uvloop (default) | asyncio: the event loop of both tiers (the
                          render server's and uvicorn's); asyncio is the fallback switch

Why the data root defaults to the user's cache rather than the repository's ./data: the
package also runs installed (no repository, maybe a read-only site-packages), the render
server and the web tier must agree on it whatever their working directories, and uploads
are per-user data that must never land in the source tree.  docker-compose sets it to a
named volume both services mount.
"""

from __future__ import annotations

import os
import tempfile
from functools import lru_cache
from typing import Annotated, Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from renderer.image import MAX_SIZE
from server.readers import DEFAULT_MAX_VOXELS
from server.storage import DEFAULT_MAX_BYTES


def default_socket() -> str:
    """$XDG_RUNTIME_DIR/permweb/render.sock, else /tmp/permweb-<uid>/render.sock."""
    xdg = os.environ.get("XDG_RUNTIME_DIR")
    base = os.path.join(xdg, "permweb") if xdg else os.path.join(tempfile.gettempdir(), f"permweb-{os.getuid()}")
    return os.path.join(base, "render.sock")


def default_data_root() -> str:
    """$XDG_CACHE_HOME/permweb/volumes, else ~/.cache/permweb/volumes."""
    cache = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(cache, "permweb", "volumes")


#: Where a Dask frame's subframes are merged (server/distributed.py): ``client`` (gathered
#: and merged by the render server) or ``cluster`` (the k-d tree as merge tasks on the
#: workers).  The default, ``client``, is the faster one up to 256³ (docs/scaling.md).
DASK_MERGES = ("client", "cluster")
DASK_MERGE = "client"

#: The event loops both tiers can run on.  uvloop (libuv) is the default: it takes a few
#: tenths of a millisecond off each hop of a request (docs/performance.md, eighth round).
#: The render server forks its workers from inside the running loop either way; the child
#: closes the loop's descriptors and never runs it (server.supervisor.after_fork).
EVENT_LOOPS = ("uvloop", "asyncio")


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="PERMWEB_", extra="ignore")

    host: str = "127.0.0.1"
    port: int = Field(8000, ge=1, le=65535)
    workers: int = Field(default_factory=lambda: os.cpu_count() or 1, ge=1, le=64)
    volumes: Annotated[list[str], NoDecode] = ["mri_head"]
    socket: str = Field(default_factory=default_socket)
    render_tcp: str | None = None
    queue_length: int = Field(16, ge=0, le=10_000)
    max_size: int = Field(MAX_SIZE, ge=16, le=MAX_SIZE)
    render_timeout: float = Field(60.0, gt=0)
    client_timeout: float = Field(120.0, gt=0)
    numba_threads: int = Field(0, ge=0, le=256)
    retry_after: int = Field(1, ge=1, le=3600)
    warmup: bool = True
    split: Literal["frames", "auto"] = "frames"
    data_root: str = Field(default_factory=default_data_root, min_length=1)
    max_upload_bytes: int = Field(DEFAULT_MAX_BYTES, ge=1)
    max_voxels: int = Field(DEFAULT_MAX_VOXELS, ge=1)
    ingest_timeout: float = Field(300.0, gt=0)
    calibration_frames: int = Field(3, ge=1, le=20)
    calibration_angles: int = Field(2, ge=1, le=2)
    calibration_timeout: float = Field(900.0, gt=0)
    dask_scheduler: str | None = Field(None, description="Dask scheduler address (tcp://HOST:8786): render frames "
                                       "on that cluster instead of forked local workers")
    dask_replicas: int = Field(0, ge=0, le=1, description="extra copy of each brick on another Dask worker (0 or 1)")
    dask_merge: Literal[DASK_MERGES] = Field(DASK_MERGE, description="where the bricks' subframes are merged")
    dask_connect_timeout: float = Field(3.0, gt=0, description="seconds to reach the Dask scheduler")
    event_loop: Literal[EVENT_LOOPS] = Field("uvloop", description="event loop of the render server and the web tier")

    @field_validator("volumes", mode="before")
    @classmethod
    def _split(cls, v):
        if isinstance(v, str):
            v = v.strip()
            if v.startswith("["):
                import json

                return json.loads(v)
            return [s.strip() for s in v.split(",") if s.strip()]
        return v

    @field_validator("volumes")
    @classmethod
    def _nonempty(cls, v):
        if not v:
            raise ValueError("at least one volume")
        return v

    @field_validator("dask_scheduler")
    @classmethod
    def _dask_address(cls, v):
        if v is not None and not v.strip():
            return None
        if v is not None and "://" not in v:
            raise ValueError(f"dask_scheduler must be an address like tcp://HOST:8786, got {v!r}")
        return v

    def run_loop(self, main) -> None:
        """Run coroutine ``main`` to completion on the configured event loop."""
        if self.event_loop == "uvloop":
            import uvloop

            uvloop.run(main)
        else:
            import asyncio

            asyncio.run(main)

    @property
    def render_address(self) -> str:
        return f"tcp:{self.render_tcp}" if self.render_tcp else f"unix:{self.socket}"


@lru_cache
def get_settings() -> Settings:
    return Settings()
