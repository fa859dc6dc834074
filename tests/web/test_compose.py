"""docker-compose.yml parses and runs the same commands as `permweb serve`, split in two
services with health checks; the Makefile's `run` target is `permweb serve`."""

from __future__ import annotations

from pathlib import Path

import yaml

from web.cli import build_parser

ROOT = Path(__file__).resolve().parents[2]


def _compose() -> dict:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def _default_services(c: dict) -> dict:
    """The services `docker compose up` starts (those in no profile)."""
    return {k: v for k, v in c["services"].items() if not v.get("profiles")}


def test_compose_parses_with_two_services_and_health_checks():
    c = _compose()
    services = _default_services(c)
    assert set(services) == {"render-server", "web"}
    for svc in services.values():
        assert svc["healthcheck"]["test"][0] == "CMD"
        assert "build" in svc and "dockerfile_inline" in svc["build"]
    assert services["web"]["depends_on"] == {"render-server": {"condition": "service_healthy"}}


def test_compose_commands_are_permweb_subcommands():
    s = _default_services(_compose())
    rs, web = s["render-server"]["command"], s["web"]["command"]
    assert rs[:2] == ["permweb", "render-server"] and web[:2] == ["permweb", "web"]
    parser = build_parser()
    ns_rs, ns_web = parser.parse_args(rs[1:]), parser.parse_args(web[1:])
    assert ns_rs.socket == ns_web.socket == "/run/permweb/render.sock"  # they meet on one socket
    hc = s["render-server"]["healthcheck"]["test"]
    assert hc[1:3] == ["permweb", "status"] and parser.parse_args(hc[2:]).socket == ns_rs.socket
    assert ns_web.host == "127.0.0.1" and ns_web.port == 8000
    mounts = {v.split(":")[1] for svc in s.values() for v in svc["volumes"]}
    assert mounts == {"/run/permweb", "/var/lib/permweb"}  # the socket, and the uploads both services see
    for svc in s.values():
        assert svc["environment"]["PERMWEB_DATA_ROOT"].startswith("/var/lib/permweb/")


def test_make_run_is_permweb_serve():
    mk = (ROOT / "Makefile").read_text().splitlines()
    i = next(i for i, line in enumerate(mk) if line.startswith("run:"))
    assert mk[i + 1].strip() == "$(VENV)/bin/permweb serve"
    ns = build_parser().parse_args(["serve"])
    assert ns.func.__name__ == "cmd_serve"


def test_dask_profile_is_a_scheduler_two_workers_and_a_render_server_pointed_at_them():
    from server.cli import settings_from_args

    c = _compose()
    s = {k: v for k, v in c["services"].items() if v.get("profiles") == ["dask"]}
    assert set(s) == {"dask-scheduler", "dask-worker-1", "dask-worker-2", "render-server-dask", "web-dask"}
    sched = s["dask-scheduler"]["command"]
    assert sched[:2] == ["dask", "scheduler"] and sched[sched.index("--port") + 1] == "8786"
    for w in ("dask-worker-1", "dask-worker-2"):
        cmd = s[w]["command"]
        assert cmd[:3] == ["dask", "worker", "tcp://dask-scheduler:8786"]
        assert s[w]["depends_on"] == {"dask-scheduler": {"condition": "service_healthy"}}
    parser = build_parser()
    rs = s["render-server-dask"]["command"]
    assert rs[:2] == ["permweb", "render-server"]
    ns_rs = parser.parse_args(rs[1:])
    assert settings_from_args(ns_rs).dask_scheduler == "tcp://dask-scheduler:8786"  # the --dask flag, parsed
    ns_web = parser.parse_args(s["web-dask"]["command"][1:])
    assert ns_web.socket == ns_rs.socket and ns_web.host == "127.0.0.1" and ns_web.port == 8001
    assert s["web-dask"]["depends_on"] == {"render-server-dask": {"condition": "service_healthy"}}
    # the dask services share a private network and publish nothing; the two stacks use two sockets
    for name in ("dask-scheduler", "dask-worker-1", "dask-worker-2", "render-server-dask"):
        assert s[name]["networks"] == ["dask"] and "ports" not in s[name]
    socket_vol = {svc: next(v.split(":")[0] for v in c["services"][svc]["volumes"] if v.endswith(":/run/permweb"))
                  for svc in ("render-server", "render-server-dask", "web-dask")}
    assert socket_vol["render-server-dask"] == socket_vol["web-dask"] != socket_vol["render-server"]
    assert "[dist]" in c["x-image"]["build"]["dockerfile_inline"]  # the image has Dask for the workers
