"""``permweb loadtest``: drive a running PermWeb with concurrent render requests (httpx,
asyncio) and report what it did.

  permweb loadtest --url http://127.0.0.1:8000 --concurrency C (--requests N | --duration S)
                   [--mix FILE] [--seed K] [--json out.json] [--timeout T] [--allow-remote]

C coroutines send requests back to back until N have been sent or S seconds have passed
(then the ones in flight finish, each within ``--timeout``): it always stops by itself.
Each request's fields are drawn from the mix (``web/loadtest_mix.yaml`` documents the
format and is the default) by a generator seeded with ``--seed``, so two runs with the same
seed send the same requests.  Targets other than loopback are refused unless
``--allow-remote``: a load test is not something to point at someone else's server by a typo.

It prints a table and (``--json``) writes the same figures: throughput, client latency
p50/p95/p99/max (all requests, and per status), status counts, bytes received, errors by
kind (connection refused, timeouts, ...), and the server's own ``X-Render-Ms`` and
``X-Queue-Ms`` percentiles beside the client's latency.
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import ipaddress
import json
import random
import socket
import sys
import time
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np

RENDER_PATH = "/api/v1/render"


class MixError(ValueError):
    pass


def default_mix_path() -> Path:
    return Path(str(resources.files("web") / "loadtest_mix.yaml"))


def load_mix(path: str | Path | None = None) -> dict:
    """The mix file (YAML or JSON), checked: every key a render field (or ``method``), every
    value ``{uniform: [lo, hi]}`` or ``{choice: weight > 0, ...}``."""
    import yaml

    from web.models import RenderRequest

    p = Path(path) if path else default_mix_path()
    try:
        mix = yaml.safe_load(p.read_text())
    except (OSError, yaml.YAMLError) as e:
        raise MixError(f"cannot read the mix {p}: {e}") from None
    if not isinstance(mix, dict) or not mix:
        raise MixError(f"{p}: the mix must be a mapping of field: distribution")
    fields = set(RenderRequest.model_fields) | {"method"}
    for k, v in mix.items():
        if k not in fields:
            raise MixError(f"{p}: {k!r} is not a render field; fields: {', '.join(sorted(fields))}")
        if not isinstance(v, dict) or not v:
            raise MixError(f"{p}: {k}: expected {{uniform: [low, high]}} or {{choice: weight, ...}}, got {v!r}")
        if "uniform" in v:
            lo_hi = v["uniform"]
            if len(v) != 1 or not (isinstance(lo_hi, list) and len(lo_hi) == 2 and all(isinstance(x, (int, float)) for x in lo_hi)
                                   and lo_hi[0] <= lo_hi[1]):
                raise MixError(f"{p}: {k}: uniform takes [low, high] with low <= high, got {lo_hi!r}")
        elif not all(isinstance(w, (int, float)) and not isinstance(w, bool) and w > 0 for w in v.values()):
            raise MixError(f"{p}: {k}: every weight must be a number > 0, got {v!r}")
    if set(mix.get("method", {"GET": 1})) - {"GET", "POST"}:
        raise MixError(f"{p}: method: GET and/or POST, got {mix['method']!r}")
    return mix


def draw(mix: dict, rng: random.Random) -> tuple[str, dict]:
    """One request: (method, fields)."""
    out = {}
    for k, v in mix.items():
        if "uniform" in v:
            lo, hi = v["uniform"]
            out[k] = round(rng.uniform(lo, hi), 3)
        else:
            out[k] = rng.choices(list(v), weights=list(v.values()))[0]
    return out.pop("method", "GET"), out


def is_loopback(url: str) -> bool:
    host = urlsplit(url).hostname
    if not host:
        return False
    try:
        addrs = {ai[4][0] for ai in socket.getaddrinfo(host, None)}
    except OSError:
        return False
    return bool(addrs) and all(ipaddress.ip_address(a.split("%")[0]).is_loopback for a in addrs)


@dataclass
class Results:
    started: float = field(default_factory=time.perf_counter)
    elapsed_s: float = 0.0
    latency_ms: list = field(default_factory=list)
    by_status: dict = field(default_factory=lambda: collections.defaultdict(list))
    errors: collections.Counter = field(default_factory=collections.Counter)
    bytes: int = 0
    render_ms: list = field(default_factory=list)
    queue_ms: list = field(default_factory=list)
    retry_after_missing: int = 0

    def add(self, status: int, ms: float, nbytes: int, headers) -> None:
        self.latency_ms.append(ms)
        self.by_status[status].append(ms)
        self.bytes += nbytes
        if status == 200:
            for key, into in (("x-render-ms", self.render_ms), ("x-queue-ms", self.queue_ms)):
                if key in headers:
                    into.append(float(headers[key]))
        elif status == 503 and "retry-after" not in headers:
            self.retry_after_missing += 1

    def summary(self, config: dict) -> dict:
        n = len(self.latency_ms) + sum(self.errors.values())
        ok = len(self.by_status.get(200, []))
        el = max(self.elapsed_s, 1e-9)
        return {
            "config": config,
            "requests": n,
            "elapsed_s": round(self.elapsed_s, 3),
            "throughput_rps": round(n / el, 3),
            "ok_rps": round(ok / el, 3),
            "status": {str(k): len(v) for k, v in sorted(self.by_status.items())},
            "errors": dict(self.errors),
            "bytes": self.bytes,
            "latency_ms": percentiles(self.latency_ms),
            "latency_ms_by_status": {str(k): percentiles(v) for k, v in sorted(self.by_status.items())},
            "server_render_ms": percentiles(self.render_ms),
            "server_queue_ms": percentiles(self.queue_ms),
            "503_without_retry_after": self.retry_after_missing,
        }


def percentiles(xs: list) -> dict:
    if not xs:
        return {"n": 0}
    a = np.asarray(xs, float)
    p50, p95, p99 = np.percentile(a, [50, 95, 99])
    return {"n": len(xs), "p50": round(float(p50), 3), "p95": round(float(p95), 3), "p99": round(float(p99), 3),
            "max": round(float(a.max()), 3), "mean": round(float(a.mean()), 3)}


async def run(url: str, concurrency: int, requests: int | None, duration: float | None, mix: dict, seed: int,
              timeout: float = 120.0, progress: bool | None = None) -> Results:
    """Send the requests; ``requests`` and/or ``duration`` bound the run (one is needed)."""
    import httpx
    from tqdm import tqdm

    if requests is None and duration is None:
        raise ValueError("give --requests or --duration")
    rng = random.Random(seed)
    res = Results()
    deadline = res.started + duration if duration is not None else None
    issued = 0
    bar = tqdm(total=requests, unit="req", disable=(not progress) if progress is not None else None, file=sys.stderr,
               desc="loadtest", dynamic_ncols=True)

    def next_request():
        nonlocal issued
        if requests is not None and issued >= requests:
            return None
        if deadline is not None and time.perf_counter() >= deadline:
            return None
        issued += 1
        return draw(mix, rng)

    async def one_worker(client: httpx.AsyncClient):
        while (item := next_request()) is not None:
            method, fields = item
            t0 = time.perf_counter()
            try:
                if method == "POST":
                    r = await client.post(url + RENDER_PATH, json=fields)
                else:
                    r = await client.get(url + RENDER_PATH, params=fields)
            except httpx.HTTPError as e:
                res.errors[type(e).__name__] += 1
            else:
                res.add(r.status_code, (time.perf_counter() - t0) * 1e3, len(r.content), r.headers)
            bar.update(1)

    limits = httpx.Limits(max_connections=concurrency, max_keepalive_connections=concurrency)
    async with httpx.AsyncClient(timeout=timeout, limits=limits) as client:
        await asyncio.gather(*(one_worker(client) for _ in range(concurrency)))
    res.elapsed_s = time.perf_counter() - res.started
    bar.close()
    return res


def table(s: dict) -> str:
    def row(label: str, p: dict) -> str:
        if not p.get("n"):
            return f"  {label:<22} {'-':>8}"
        return f"  {label:<22} {p['n']:>8} {p['p50']:>10.1f} {p['p95']:>10.1f} {p['p99']:>10.1f} {p['max']:>10.1f}"

    c = s["config"]
    lines = [f"permweb loadtest: {c['url']}, concurrency {c['concurrency']}, seed {c['seed']}, {s['requests']} requests "
             f"in {s['elapsed_s']:.1f} s",
             f"  throughput {s['throughput_rps']:.2f} req/s ({s['ok_rps']:.2f} 200/s), {s['bytes'] / 1e6:.2f} MB received",
             f"  status {', '.join(f'{k}: {v}' for k, v in s['status'].items()) or '-'}; errors "
             f"{', '.join(f'{k}: {v}' for k, v in s['errors'].items()) or 'none'}",
             f"  {'ms':<22} {'n':>8} {'p50':>10} {'p95':>10} {'p99':>10} {'max':>10}",
             row("client latency", s["latency_ms"])]
    lines += [row(f"  status {k}", p) for k, p in s["latency_ms_by_status"].items()]
    lines += [row("server X-Render-Ms", s["server_render_ms"]), row("server X-Queue-Ms", s["server_queue_ms"])]
    return "\n".join(lines)


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("loadtest", help="drive a running PermWeb with concurrent render requests and report")
    p.add_argument("--url", default="http://127.0.0.1:8000", help="the web tier (default http://127.0.0.1:8000)")
    p.add_argument("--concurrency", type=int, default=4, help="requests in flight at once (default 4)")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--requests", type=int, help="send this many requests")
    g.add_argument("--duration", type=float, help="send requests for this many seconds")
    p.add_argument("--mix", default=None, help="request mix, YAML or JSON (default: web/loadtest_mix.yaml)")
    p.add_argument("--seed", type=int, default=0, help="seed of the request generator (default 0)")
    p.add_argument("--json", default=None, metavar="OUT.json", help="also write the figures as JSON")
    p.add_argument("--timeout", type=float, default=120.0, help="per-request timeout in seconds (default 120)")
    p.add_argument("--allow-remote", action="store_true", help="allow a target that is not loopback")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=main)
    return p


def main(ns: argparse.Namespace) -> int:
    url = ns.url.rstrip("/")
    if urlsplit(url).scheme not in ("http", "https"):
        print(f"permweb loadtest: --url must be http(s)://host:port, got {ns.url!r}", file=sys.stderr)
        return 2
    if not ns.allow_remote and not is_loopback(url):
        print(f"permweb loadtest: {urlsplit(url).hostname!r} is not a loopback address; pass --allow-remote to load a "
              f"remote server", file=sys.stderr)
        return 2
    for name in ("concurrency", "requests", "duration", "timeout"):
        v = getattr(ns, name)
        if v is not None and v <= 0:
            print(f"permweb loadtest: --{name} must be > 0, got {v}", file=sys.stderr)
            return 2
    try:
        mix = load_mix(ns.mix)
    except MixError as e:
        print(f"permweb loadtest: {e}", file=sys.stderr)
        return 2
    res = asyncio.run(run(url, ns.concurrency, ns.requests, ns.duration, mix, ns.seed, ns.timeout,
                          progress=False if ns.no_progress else None))
    config = {"url": url, "concurrency": ns.concurrency, "requests": ns.requests, "duration": ns.duration,
              "mix": str(ns.mix or default_mix_path()), "seed": ns.seed}
    s = res.summary(config)
    print(table(s))
    if ns.json:
        Path(ns.json).write_text(json.dumps(s, indent=2) + "\n")
    return 0
