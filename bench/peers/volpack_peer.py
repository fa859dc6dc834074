"""VolPack (Lacroute's shear-warp, Debian ``libvolpack1``) as a peer, through a small C driver.

The driver (``volpack_driver.c`` beside this file) is compiled by :func:`build` into a
temporary directory with the system compiler against ``-lvolpack``; the binary is never
committed.  One driver process holds one volume and answers ``raw`` (the raw volume with
its min-max octree) or ``cls`` (the preclassified run-length volume) with the frame's
milliseconds, so the benchmark can interleave VolPack frames with PermWeb's and VTK's.

Set-up: the row's TF tabulated at v = 0..255 as VolPack's classifier table and colours, voxels below 1/255 opacity
transparent (VP_MIN_VOXEL_OPACITY), early termination at the same 0.95
(VP_MAX_RAY_OPACITY), shaded rows use VolPack's own normals
(vpVolumeNormals) and shading table (vpShadeTable) with Phong ka .3 kd .6 ks .3 n 20 and a
headlight.  VolPack knows no voxel spacing: the (near-isotropic) head is rendered as cubic
voxels.  Shaded colours: VolPack's lookup shader mixes materials by weight, so a
white Phong material is weighted by the mean of the TF's colour (exact for grey TFs).
VolPack is single-threaded and has no trilinear mode (shear-warp resamples
each slice bilinearly and composites slices along the principal axis; no MIP).
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
SOURCE = HERE / "volpack_driver.c"
HEADER = Path("/usr/include/volpack.h")


class Unavailable(RuntimeError):
    pass


def build(workdir: Path) -> Path:
    """Compile the driver into ``workdir``; Unavailable says exactly why it could not be."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise Unavailable("no C compiler (cc/gcc) on PATH")
    if not HEADER.exists():
        raise Unavailable(f"{HEADER} missing: apt-get install libvolpack1 libvolpack1-dev")
    exe = workdir / "volpack_driver"
    r = subprocess.run([cc, "-O2", "-std=gnu99", "-o", str(exe), str(SOURCE), "-lvolpack", "-lm"],
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise Unavailable(f"compiling the VolPack driver failed: {r.stderr.strip()[:400]}")
    return exe


class VolPackPeer:
    """One driver process over one uint8 volume, one mode (unshaded or shaded), one view."""

    def __init__(self, data: np.ndarray, R: np.ndarray, size: int, shaded: bool, tf, ert: float = 0.95):
        """``tf``: a renderer.transfer.TransferFunction in the volume's uint8 units."""
        if data.dtype != np.uint8:
            raise Unavailable(f"the VolPack driver takes uint8 volumes, got {data.dtype}")
        self._tmp = tempfile.TemporaryDirectory(prefix="permweb-volpack-")
        tmp = Path(self._tmp.name)
        exe = build(tmp)
        raw = tmp / "volume.raw"
        np.ascontiguousarray(data).tofile(raw)
        table = tf(np.arange(256, dtype=np.float64))  # [256, 4] r g b a, exact at each uint8 value
        tfile = tmp / "tf.f32"
        np.concatenate([table[:, 3], table[:, :3].ravel()]).astype(np.float32).tofile(tfile)
        nz, ny, nx = data.shape
        self.size = int(size)
        args = [str(exe), str(raw), str(nx), str(ny), str(nz), "shaded" if shaded else "unshaded",
                str(self.size), repr(float(ert)), str(tfile), *(repr(float(x)) for x in np.asarray(R, float).ravel())]
        self.proc = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, bufsize=1)
        self.octree_ms = self._read_value("octree_ms")
        self.classify_ms = self._read_value("classify_ms")
        raw.unlink()  # the driver has read it

    def _read_value(self, key: str) -> float:
        line = self.proc.stdout.readline()
        if not line.startswith(key + " "):
            err = self.proc.stderr.read() if self.proc.poll() is not None else ""
            raise Unavailable(f"VolPack driver: expected {key!r}, got {line.strip()!r} {err.strip()[:400]}")
        return float(line.split()[1])

    def render(self, kind: str) -> float:
        """One frame; kind "raw" (raw volume + min-max octree) or "cls" (preclassified)."""
        self.proc.stdin.write(kind + "\n")
        self.proc.stdin.flush()
        return self._read_value("ms")

    def image(self) -> np.ndarray:
        """The last frame, float RGB [0, 1] (VolPack's own orientation, not aligned to PermWeb's)."""
        out = Path(self._tmp.name) / "image.rgb"
        self.proc.stdin.write(f"img {out}\n")
        self.proc.stdin.flush()
        if self.proc.stdout.readline().strip() != "ok":
            raise Unavailable("VolPack driver could not write its image")
        return np.fromfile(out, dtype=np.uint8).reshape(self.size, self.size, 3).astype(np.float32) / 255.0

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.stdin.write("quit\n")
                self.proc.stdin.flush()
                self.proc.wait(timeout=10)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
        self._tmp.cleanup()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
