"""Fixtures: the real render server and the real web tier (uvicorn, `permweb web`) on a free
loopback port, as child processes.  Nothing of the renderer is mocked."""

from __future__ import annotations

import pytest

from server.testing import running_stack


@pytest.fixture(scope="session")
def stack(tmp_path_factory, phantom_path):
    """Render server (head + 32^3 phantom, 2 workers, 8 queue slots) + web tier, shared by
    every test module that asks for it (one start-up and warm-up per run).  Its users leave
    it as they found it: counters are read as differences, calibrations are waited out; a
    test that kills a worker or the server takes :func:`own_stack` or :func:`small_stack`."""
    with running_stack(tmp_path_factory.mktemp("stack"), ["mri_head", phantom_path], workers=2, queue_length=8) as s:
        yield s


@pytest.fixture
def own_stack(tmp_path, phantom_path):
    """A throw-away stack like :func:`stack` (2 workers, 8 queue slots), for a test that kills a worker."""
    with running_stack(tmp_path, ["mri_head", phantom_path], workers=2, queue_length=8) as s:
        yield s


@pytest.fixture
def small_stack(tmp_path, phantom_path):
    """A throw-away stack (1 worker, no queue) for tests that overload or kill it."""
    with running_stack(tmp_path, ["mri_head", phantom_path], workers=1, queue_length=0) as s:
        yield s
