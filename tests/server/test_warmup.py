"""The render workers' warm-up (server.worker.warm_up) compiles every kernel type the form
and the API can reach, so no request compiles one (seconds) after ``/health/render`` said
ready: in a fresh interpreter, after the warm-up, one frame per choice of every choice
parameter and per numeric knob that selects a code path, over the four composite bases,
adds no signature to any numba dispatcher of the kernel package.  For the dtypes of an MRI
(uint8), a CT (int16) and a float volume."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

PROBE = textwrap.dedent('''
    import json, sys
    import numpy as np
    from renderer.image import encode
    from renderer.params import PARAM_CHOICES, RenderParams
    from renderer.pipeline import render
    from renderer.volume import Volume
    from server.volumes import builtin_head
    from server.worker import warm_up
    from tests.renderer.kernel_signatures import signature_counts as signatures

    head = builtin_head()
    dtype = np.dtype(sys.argv[1])
    data = head.data.astype(dtype) * (8 if dtype == np.int16 else 1)  # a CT's range of values
    data.flags.writeable = False  # as a worker maps it (shared memory, read-only)
    vol = Volume(data, head.spacing, name="v", modality="MRI")
    warm_up({"v": vol})
    before = signatures()
    knobs = [{"ert": 0.95}, {"ert": 1.0}, {"octree_threshold": 10.0}, {"sampling": 0.5}, {"sampling": 2.0},
             {"zoom": 2.0}, {"ks": 0.0}, {"shininess": 1.0}]
    bases = [{}, {"shading": True}, {"classification": "post"}, {"shading": True, "classification": "post"}]
    compiled, frames = [], 0
    for base in bases:
        for change in [{p: v} for p, vals in PARAM_CHOICES.items() for v in vals] + knobs:
            rp = RenderParams(rx=20.0, ry=30.0, **{**base, **change})
            res = render(vol, rp)
            encode(res.image, "png", 64, res.grey)
            frames += 1
            now = signatures()
            grew = sorted(k for k in now if now[k] > before.get(k, 0))
            if grew:
                compiled.append([{**base, **change}, grew])
                before = now
    print(json.dumps({"frames": frames, "compiled": compiled}))
''')


@pytest.mark.parametrize("dtype", ["|u1", "<i2", "<f4"])
def test_no_form_choice_compiles_a_kernel_after_the_warm_up(dtype):
    out = subprocess.run([sys.executable, "-c", PROBE, dtype], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["frames"] > 100
    assert got["compiled"] == [], got["compiled"]
