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
"""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("vtk", reason="the peer benchmark needs the optional extra: pip install -e .[bench]")

from bench.common import rms255  # noqa: E402
from bench.peers import scenes  # noqa: E402
from bench.peers.vtk_peer import VtkPeer  # noqa: E402
from renderer import RenderParams, Volume, render  # noqa: E402
from renderer.phantoms import sphere  # noqa: E402

TOL = {"unshaded": 3.0, "mip": 3.0, "shaded": 10.0}


@pytest.fixture(scope="module")
def smooth32():
    data, _ = sphere(32, radius_frac=0.35, width=4.0)
    return Volume(np.rint(data * 255).astype(np.uint8), name="sphere32")


@pytest.mark.parametrize("case", ["unshaded", "mip", "shaded"])
def test_vtk_and_permweb_show_the_same_picture(smooth32, case):
    tf = scenes.ramp_tf()
    mode = "mip" if case == "mip" else "composite"
    p = RenderParams(*scenes.DEFAULT_VIEW, mode=mode, tf=tf, shading=case == "shaded", ert=scenes.ERT,
                     **scenes.SHADING)
    res = render(smooth32, p)
    peer = VtkPeer(smooth32.data, smooth32.spacing)
    st = smooth32.stats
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
