"""``permweb`` command line: ``render`` one image; ``serve`` the web service (see README).

Render options are generated from :class:`renderer.pipeline.RenderParams` and its
registries, so the CLI, the REST API and the HTML form share parameter names.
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
    from server.volumes import load_volume

    out = Path(ns.output)
    fmt = out.suffix.lstrip(".").lower()
    if fmt not in FORMATS:
        print(f"permweb render: output must end in one of {', '.join('.' + f for f in FORMATS)}, got {out.name!r}", file=sys.stderr)
        return 2
    try:
        volume = load_volume(ns.volume)
        params = params_from_args(ns)
        t0 = time.perf_counter()
        res = render(volume, params)
        data = encode(res.image, fmt, ns.size, grey=res.grey)
    except (ValueError, KeyError) as e:
        print(f"permweb render: {e}", file=sys.stderr)
        return 2
    out.write_bytes(data)
    ms = (time.perf_counter() - t0) * 1e3
    print(f"{out}: {res.image.shape[1]}x{res.image.shape[0]} {fmt}, {len(data)} bytes, {ms:.1f} ms; {res.stages_header()}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="permweb", description="Permutation-warping volume renderer")
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("render", help="render one image to .png, .gif or .npy")
    r.add_argument("--volume", default="mri_head", help="built-in name or file path (default: mri_head)")
    add_render_options(r)
    r.add_argument("--size", type=int, default=None, help="longer side of the png/gif in pixels (default: native)")
    r.add_argument("-o", "--output", required=True)
    r.set_defaults(func=cmd_render)
    return ap


def main(argv: list[str] | None = None) -> int:
    ns = build_parser().parse_args(argv)
    return ns.func(ns)


if __name__ == "__main__":
    sys.exit(main())
