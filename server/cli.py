"""The render server's command line: ``python -m server`` / ``permweb render-server``, and
the server options ``permweb serve`` shares.  Flags override the ``PERMWEB_*`` settings
(server/config.py); the result is one :class:`~server.config.Settings`."""

from __future__ import annotations

import argparse
import sys

#: Flags (argparse dest) that map one-to-one onto Settings fields.
SETTINGS_FLAGS = ("volumes", "workers", "socket", "render_tcp", "queue_length", "numba_threads", "host", "port", "split",
                  "data_root", "dask_scheduler", "dask_replicas", "dask_merge", "event_loop")

#: Flags written from their Settings field (type, choices, help): dest -> flag.
FIELD_FLAGS = {"dask_scheduler": "--dask", "dask_replicas": "--dask-replicas", "dask_merge": "--dask-merge",
               "event_loop": "--event-loop"}


def field_flag(ap: argparse.ArgumentParser, dest: str, flag: str) -> None:
    """A flag generated from ``Settings.<dest>``: its type, choices and description."""
    import typing

    from .config import Settings

    f = Settings.model_fields[dest]
    env = f"PERMWEB_{dest.upper()}"
    args = [a for a in typing.get_args(f.annotation) if a is not type(None)] or [f.annotation]
    kw: dict = {"dest": dest, "default": None, "help": f"{f.description} (default: {env} or {f.default!r})"}
    if typing.get_origin(f.annotation) is typing.Literal:
        kw["choices"] = typing.get_args(f.annotation)
    elif args[0] in (int, float):
        kw["type"] = args[0]
    if dest == "dask_scheduler":
        kw["metavar"] = "tcp://HOST:8786"
    ap.add_argument(flag, **kw)


def add_server_options(ap: argparse.ArgumentParser) -> None:
    """Options shared by `permweb render-server` and `permweb serve` (defaults: PERMWEB_ settings)."""
    ap.add_argument("--volume", action="append", dest="volumes", metavar="NAME_OR_PATH",
                    help="volume to load besides PERMWEB_VOLUMES (default mri_head); repeatable")
    ap.add_argument("--no-default-volumes", action="store_true",
                    help="load only the --volume ones, not PERMWEB_VOLUMES / the built-in head")
    ap.add_argument("--workers", type=int, default=None, help="render workers (default: CPU count)")
    ap.add_argument("--socket", default=None, help="Unix socket path of the render server")
    ap.add_argument("--render-tcp", default=None, metavar="127.0.0.1:PORT", help="also/instead listen on TCP loopback")
    ap.add_argument("--queue-length", type=int, default=None, help="requests that may wait before 'busy'")
    ap.add_argument("--numba-threads", type=int, default=None, help="numba threads per job (0 = adaptive)")
    ap.add_argument("--no-warmup", action="store_true", help="skip the per-worker JIT warm-up")
    ap.add_argument("--split", choices=("frames", "auto"), default=None,
                    help="frames: one whole frame per worker (default); auto: a lone request is cut into bricks across idle workers")
    ap.add_argument("--data-root", default=None,
                    help="where uploads are stored (default: PERMWEB_DATA_ROOT or ~/.cache/permweb/volumes)")
    for dest, flag in FIELD_FLAGS.items():
        field_flag(ap, dest, flag)
    ap.add_argument("--log-level", default="INFO")


def settings_from_args(ns: argparse.Namespace):
    """The PERMWEB_* settings with the flags given in ``ns`` put over them."""
    from .config import Settings

    over = {k: getattr(ns, k) for k in SETTINGS_FLAGS if getattr(ns, k, None) is not None}
    if over.get("volumes") and not getattr(ns, "no_default_volumes", False):
        # --volume adds to the configured volumes (the built-in head stays unless asked otherwise)
        base = Settings().volumes
        over["volumes"] = base + [v for v in over["volumes"] if v not in base]
    if getattr(ns, "no_warmup", False):
        over["warmup"] = False
    return Settings(**over)


def run_from_args(ns: argparse.Namespace) -> int:
    from .render_server import log, run

    try:
        settings = settings_from_args(ns)
    except ValueError as e:  # pydantic's ValidationError: a flag out of range
        import logging

        logging.basicConfig(level=ns.log_level.upper())
        log.error("cannot start: %s", e)
        return 2
    return run(settings, ns.log_level)


def run_process(settings, log_level: str = "INFO") -> None:
    """The body of the render server's own process when `permweb serve` starts it
    (multiprocessing, spawn: a fresh interpreter handed this Settings object)."""
    from .render_server import run

    sys.exit(run(settings, log_level))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="permweb render-server", description="Persistent render server (forks render workers)")
    add_server_options(ap)
    return run_from_args(ap.parse_args(argv))
