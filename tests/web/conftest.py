"""Fixtures: the real render server and the real web tier (uvicorn, `permweb web`) on a free
loopback port, as child processes.  Nothing of the renderer is mocked."""

from __future__ import annotations

import numpy as np
import pytest

from renderer.phantoms import sphere
from server.testing import start_render_server, start_web

#: A head render that takes seconds in one worker.
SLOW = {"rx": 30.0, "sampling": 3.0, "shading": True, "tf": "mri_head"}


@pytest.fixture(scope="session")
def phantom_path(tmp_path_factory):
    p = tmp_path_factory.mktemp("vol") / "ball32.npy"
    np.save(p, sphere(32)[0])
    return str(p)


@pytest.fixture(scope="module")
def stack(tmp_path_factory, phantom_path):
    """Render server (head + 32^3 phantom, 2 workers, 8 queue slots) + web tier."""
    tmp = tmp_path_factory.mktemp("stack")
    rs = start_render_server(tmp, ["mri_head", phantom_path], workers=2, queue_length=8)
    try:
        web = start_web(tmp, rs.socket_path)
    except BaseException:
        rs.stop()
        raise
    yield rs, web
    web.stop()
    rs.stop()


@pytest.fixture
def small_stack(tmp_path, phantom_path):
    """A throw-away stack (1 worker, no queue) for tests that overload or kill it."""
    rs = start_render_server(tmp_path, ["mri_head", phantom_path], workers=1, queue_length=0)
    try:
        web = start_web(tmp_path, rs.socket_path)
    except BaseException:
        rs.stop()
        raise
    yield rs, web
    web.stop()
    rs.stop()
