"""Fixtures: the real render server and the real web tier (uvicorn, `permweb web`) on a free
loopback port, as child processes.  Nothing of the renderer is mocked."""

from __future__ import annotations

import numpy as np
import pytest

from renderer.phantoms import sphere
from server.testing import running_stack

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
    with running_stack(tmp_path_factory.mktemp("stack"), ["mri_head", phantom_path], workers=2, queue_length=8) as s:
        yield s


@pytest.fixture
def small_stack(tmp_path, phantom_path):
    """A throw-away stack (1 worker, no queue) for tests that overload or kill it."""
    with running_stack(tmp_path, ["mri_head", phantom_path], workers=1, queue_length=0) as s:
        yield s
