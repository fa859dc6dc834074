"""Smoke test of the peer benchmark (bench/peers): the harness runs, and VTK's and
PermWeb's renders of the same 32^3 scene show the same picture.

Tolerances, stated before the first comparison of this scene was measured (RMS over every
pixel and the three colour channels, 0-255 scale, premultiplied over black):
  composite, ramp TF, unshaded   <= 3.0
  MIP                            <= 3.0
  composite, ramp TF, shaded     <= 10.0 (the two renderers shade differently: VTK with
                                 quantised normals per voxel, PermWeb per sample/voxel)
The scene is a smooth sphere (4-voxel edge ramp), so the RMS measures conventions (camera,
TF, opacity per unit length, shading), not how each renderer samples a 1-voxel-thin shell.

Measured on that sphere (the numbers are in docs/performance.md): unshaded passed; MIP and
shaded exceeded the tolerances above, shaded even after the headlight got a white ambient
colour.  The shaded excess is a model difference, not a set-up error: inside the sphere the
gradient vanishes, where PermWeb lights with ka + kd and VTK's shader with ka alone
(vtkEncodedGradientShader's ZeroNormalDiffuseIntensity is 0 and the fixed-point mapper does
not expose its shader).  MIP differs only along the silhouette's steep 4-voxel edge.  So MIP
and shaded are checked on a Gaussian blob instead (smooth everywhere, no zero-gradient
region), with the same tolerances, stated again before measuring the blob.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from bench.common import rms255
from bench.peers import scenes
from renderer import RenderParams, Volume, render
from tests.conftest import require

try:
    from bench.peers.vtk_peer import VtkPeer
except ImportError:  # vtk missing: every test below fails under CI=true, skips elsewhere
    VtkPeer = None


@pytest.fixture(autouse=True)
def _vtk_installed():
    require(VtkPeer is not None, "vtk (the peer benchmark's VTK ray caster)", "pip install -e .[bench] (make test does)")
from renderer.phantoms import sphere  # noqa: E402

TOL = {"unshaded": 3.0, "mip": 3.0, "shaded": 10.0}


@pytest.fixture(scope="module")
def smooth32():
    data, _ = sphere(32, radius_frac=0.35, width=4.0)
    return Volume(np.rint(data * 255).astype(np.uint8), name="sphere32")


@pytest.fixture(scope="module")
def blob32():
    n = 32
    z, y, x = np.mgrid[0:n, 0:n, 0:n].astype(np.float64) - (n - 1) / 2.0
    data = 255.0 * np.exp(-(x * x + y * y + z * z) / (2.0 * (0.2 * n) ** 2))
    return Volume(np.rint(data).astype(np.uint8), name="blob32")


@pytest.mark.parametrize("case", ["unshaded", "mip", "shaded"])
def test_vtk_and_permweb_show_the_same_picture(smooth32, blob32, case):
    vol = smooth32 if case == "unshaded" else blob32

    tf = scenes.ramp_tf()
    mode = "mip" if case == "mip" else "composite"
    p = RenderParams(*scenes.DEFAULT_VIEW, mode=mode, tf=tf, shading=case == "shaded", ert=scenes.ERT,
                     **scenes.SHADING)
    res = render(vol, p)
    peer = VtkPeer(vol.data, vol.spacing)
    st = vol.stats
    peer.set_tf(scenes.mip_tf(st["vmin"], st["vmax"]) if mode == "mip" else tf)
    peer.set_mode(mode)
    peer.set_shading(case == "shaded", **scenes.SHADING)
    peer.set_view(res.geometry)
    peer.render()
    img = peer.image()
    assert img.shape[:2] == res.image.shape[:2]
    assert img.max() > 0.05 and res.image[..., :3].max() > 0.05  # something is drawn
    assert rms255(res.image, img) <= TOL[case]


def test_harness_quick_run(tmp_path):
    from bench.peers import run

    out = tmp_path / "peers.json"
    md = tmp_path / "performance.md"
    assert run.main(["--quick", "--frames", "2", "--json", str(out), "--docs", str(md)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert rows and all(r["permweb_ms"] > 0 and r["vtk_ms"] > 0 for r in rows)
    assert all(np.isfinite(r["rms"]) for r in rows)
    text = md.read_text()
    assert "<!-- peers:begin -->" in text and "<!-- peers:end -->" in text
    # a second run replaces the section instead of adding one
    md.write_text("# mine\n\nhand-written\n\n" + text + "\nafter\n")
    assert run.main(["--quick", "--frames", "1", "--scenes", "tiny", "--json", str(out), "--docs", str(md)]) == 0
    text2 = md.read_text()
    assert text2.count("<!-- peers:begin -->") == 1 and "hand-written" in text2 and "after" in text2


@pytest.mark.slow
def test_harness_quick_run_through_the_service(tmp_path):
    """--service: the same rows through a real render server + web tier (X-Render-Ms)."""
    from bench.peers import run

    out = tmp_path / "peers.json"
    assert run.main(["--quick", "--frames", "1", "--service", "--no-threads", "--no-volpack",
                     "--json", str(out), "--no-docs"]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert rows and all(r["service_render_ms"] > 0 and r["service_http_ms"] >= r["service_render_ms"] for r in rows)
