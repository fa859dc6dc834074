"""``permweb`` command line (see README).

  permweb render          one image to .png / .gif / .npy, in this process
  permweb serve           render server + web tier together (``make run``)
  permweb render-server   the persistent render server alone (also ``python -m server``)
  permweb web             the web tier alone, talking to a running render server
  permweb status          ask the render server (exit 0 when a worker is ready)
  permweb loadtest        concurrent render requests against a running web tier (web/loadtest.py)

Render options are generated from :class:`renderer.pipeline.RenderParams` and its
registries, so the CLI, the REST API and the HTML form share parameter names.  Server
options default to the ``PERMWEB_*`` settings (server/config.py); flags override them.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

from renderer.image import FORMATS, encode
from renderer.pipeline import PARAM_CHOICES, RenderParams, render


def add_render_options(p: argparse.ArgumentParser) -> None:
    for f in dataclasses.fields(RenderParams):
        flag = f"--{f.name.replace('_', '-')}"
        if f.type in (bool, "bool"):
            p.add_argument(flag, action=argparse.BooleanOptionalAction, default=f.default)
        elif f.name in PARAM_CHOICES:
            p.add_argument(flag, choices=PARAM_CHOICES[f.name], default=f.default)
        else:
            p.add_argument(flag, type=float, default=f.default)


def params_from_args(ns: argparse.Namespace) -> RenderParams:
    return RenderParams(**{f.name: getattr(ns, f.name) for f in dataclasses.fields(RenderParams)})


def cmd_render(ns: argparse.Namespace) -> int:
    from server.scene import tf_from_json, window_tf
    from server.volumes import load_volume

    out = Path(ns.output)
    fmt = out.suffix.lstrip(".").lower()
    if fmt not in FORMATS:
        print(f"permweb render: output must end in one of {', '.join('.' + f for f in FORMATS)}, got {out.name!r}", file=sys.stderr)
        return 2
    window = (ns.window_center, ns.window_width)
    if (window[0] is None) != (window[1] is None):
        print("permweb render: window/level needs both --window-center and --window-width", file=sys.stderr)
        return 2
    try:
        volume = load_volume(ns.volume)
        params = params_from_args(ns)
        if window[0] is not None:  # the same grey window ramp as the API's window_center/window_width
            params = params.with_(tf=tf_from_json(window_tf(*window), volume.stats))
        t0 = time.perf_counter()
        res = render(volume, params)
        data = encode(res.image, fmt, ns.size, grey=res.grey)
    except (ValueError, KeyError, OSError) as e:  # readers.VolumeError is a ValueError
        print(f"permweb render: {e}", file=sys.stderr)
        return 2
    try:
        out.write_bytes(data)
    except OSError as e:
        print(f"permweb render: cannot write {out}: {e.strerror or e}", file=sys.stderr)
        return 2
    ms = (time.perf_counter() - t0) * 1e3
    print(f"{out}: {res.image.shape[1]}x{res.image.shape[0]} {fmt}, {len(data)} bytes, {ms:.1f} ms; {res.stages_header()}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="permweb", description="Permutation-warping volume renderer")
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("render", help="render one image to .png, .gif or .npy")
    r.add_argument("--volume", default="mri_head", help="built-in name, volume file or DICOM series folder (default: mri_head)")
    add_render_options(r)
    r.add_argument("--window-center", type=float, default=None, help="window/level centre in data units (with --window-width; replaces --tf)")
    r.add_argument("--window-width", type=float, default=None, help="window/level width in data units, > 0")
    r.add_argument("--size", type=int, default=None, help="longer side of the png/gif in pixels (default: native)")
    r.add_argument("-o", "--output", required=True)
    r.set_defaults(func=cmd_render)

    from server.cli import FIELD_FLAGS, add_server_options, field_flag

    rs = sub.add_parser("render-server", help="run the persistent render server (forks render workers)")
    add_server_options(rs)
    rs.set_defaults(func=cmd_render_server)

    sv = sub.add_parser("serve", help="run render server + web tier (http://127.0.0.1:8000 by default)")
    add_server_options(sv)
    _add_web_options(sv)
    sv.set_defaults(func=cmd_serve)

    w = sub.add_parser("web", help="run the web tier only, against a running render server")
    _add_web_options(w)
    w.add_argument("--socket", default=None, help="render server Unix socket path")
    w.add_argument("--render-tcp", default=None, metavar="127.0.0.1:PORT", help="render server TCP loopback address")
    w.add_argument("--data-root", default=None, help="where uploads are stored (default: PERMWEB_DATA_ROOT or ~/.cache/permweb/volumes)")
    w.add_argument("--log-level", default="INFO")
    field_flag(w, "event_loop", FIELD_FLAGS["event_loop"])
    w.set_defaults(func=cmd_web)

    from web.loadtest import add_parser as add_loadtest

    add_loadtest(sub)

    st = sub.add_parser("status", help="render server status; exit 0 ready, 1 warming up, 2 unreachable")
    st.add_argument("--socket", default=None, help="render server Unix socket path")
    st.add_argument("--render-tcp", default=None, metavar="127.0.0.1:PORT")
    st.add_argument("--memory", action="store_true", help="RSS / PSS of every render-server process")
    st.add_argument("--json", action="store_true")
    st.set_defaults(func=cmd_status)
    return ap


def _add_web_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--host", default=None, help="web tier bind address (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=None, help="web tier port (default 8000)")


def _settings(ns: argparse.Namespace):
    from server.cli import settings_from_args

    return settings_from_args(ns)


def cmd_render_server(ns: argparse.Namespace) -> int:
    from server.cli import run_from_args

    return run_from_args(ns)


def cmd_serve(ns: argparse.Namespace) -> int:
    import logging

    from web.serve import serve

    logging.basicConfig(level=ns.log_level.upper())
    return serve(_settings(ns), ns.log_level)


def cmd_web(ns: argparse.Namespace) -> int:
    import logging

    from web.serve import run_web

    logging.basicConfig(level=ns.log_level.upper())
    run_web(_settings(ns), ns.log_level)
    return 0


def cmd_status(ns: argparse.Namespace) -> int:
    from server.protocol import Address
    from web.serve import status

    return status(Address.parse(_settings(ns).render_address), ns.memory, ns.json)


def main(argv: list[str] | None = None) -> int:
    ns = build_parser().parse_args(argv)
    return ns.func(ns)


if __name__ == "__main__":
    sys.exit(main())
