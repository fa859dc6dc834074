"""docker-compose.yml parses and runs the same commands as `permweb serve`, split in two
services with health checks; the Makefile's `run` target is `permweb serve`."""

from __future__ import annotations

from pathlib import Path

import yaml

from web.cli import build_parser

ROOT = Path(__file__).resolve().parents[2]


def _compose() -> dict:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def test_compose_parses_with_two_services_and_health_checks():
    c = _compose()
    services = c["services"]
    assert set(services) == {"render-server", "web"}
    for svc in services.values():
        assert svc["healthcheck"]["test"][0] == "CMD"
        assert "build" in svc and "dockerfile_inline" in svc["build"]
    assert services["web"]["depends_on"] == {"render-server": {"condition": "service_healthy"}}


def test_compose_commands_are_permweb_subcommands():
    s = _compose()["services"]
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
