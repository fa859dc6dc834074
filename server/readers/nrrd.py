"""NRRD (``.nrrd``, ``.nhdr`` + detached data) through pynrrd; see the package docstring."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from renderer.volume import Volume

from .common import DEFAULT_MAX_VOXELS, VolumeError, check_max_voxels, check_voxels, make_volume, volume_name


def _nrrd_spacing(label: str, header: dict) -> tuple[float, float, float]:
    """Spacing in NRRD axis order (fastest first) from space directions or spacings."""
    dirs = header.get("space directions")
    if dirs is not None:
        out = []
        for i, row in enumerate(dirs):
            if row is None:
                raise VolumeError(f"{label}: NRRD space direction of axis {i} is 'none' (not a spatial axis)")
            v = np.asarray(row, dtype=np.float64)
            if not np.isfinite(v).all():
                raise VolumeError(f"{label}: NRRD space direction of axis {i} is 'none' or not finite: {row}")
            n = float(np.linalg.norm(v))
            if not n > 0:
                raise VolumeError(f"{label}: NRRD space direction of axis {i} has zero length")
            out.append(n)
        return tuple(out)  # type: ignore[return-value]
    sp = header.get("spacings")
    if sp is not None:
        out = []
        for i, s in enumerate(sp):
            s = float(s)
            if math.isnan(s):
                s = 1.0  # NaN = "unknown" in NRRD
            if not (math.isfinite(s) and s != 0):
                raise VolumeError(f"{label}: NRRD spacing of axis {i} must be a non-zero number, got {s}")
            out.append(abs(s))
        return tuple(out)  # type: ignore[return-value]
    return (1.0, 1.0, 1.0)


def read_nrrd(path: str | Path, *, max_voxels: int = DEFAULT_MAX_VOXELS, modality: str | None = None) -> Volume:
    """NRRD (.nrrd attached, .nhdr detached) -> Volume; spacing from the header."""
    import nrrd  # noqa: PLC0415

    path = Path(path)
    label = path.name
    max_voxels = check_max_voxels(max_voxels)
    try:
        header = nrrd.read_header(str(path))
    except Exception as e:
        raise VolumeError(f"{label}: not a readable NRRD header: {e}") from None
    dim = int(header.get("dimension", 0))
    sizes = [int(s) for s in header.get("sizes", [])]
    if dim != 3 or len(sizes) != 3:
        raise VolumeError(f"{label}: NRRD has {dim} dimensions (sizes {sizes}); expected a 3-D volume")
    if min(sizes) < 1:
        raise VolumeError(f"{label}: NRRD is empty, sizes {sizes}")
    check_voxels(label, sizes[::-1], max_voxels)
    spacing_xyz = _nrrd_spacing(label, header)
    datafile = header.get("data file", header.get("datafile"))
    if datafile is not None:
        df = str(datafile).strip()
        if df.upper().startswith("LIST") or "%" in df:
            raise VolumeError(f"{label}: NRRD data file lists / patterns ({df!r}) are not supported; use one data file")
        base = path.parent.resolve()
        target = (base / df).resolve()
        if Path(df).is_absolute() or not target.is_relative_to(base):
            raise VolumeError(f"{label}: NRRD data file {df!r} must lie in the header's directory")
        if not target.is_file():
            raise VolumeError(f"{label}: NRRD data file {df!r} does not exist")
    try:
        data, _ = nrrd.read(str(path), index_order="C")
    except Exception as e:
        raise VolumeError(f"{label}: cannot read the NRRD voxel data (truncated file?): {e}") from None
    data = np.asarray(data)
    if data.shape != tuple(sizes[::-1]):
        raise VolumeError(f"{label}: NRRD data shape {data.shape} does not match sizes {sizes}")
    if data.dtype.kind not in "uifb":
        raise VolumeError(f"{label}: NRRD type {data.dtype} is not a scalar integer or float type")
    return make_volume(label, data, spacing_xyz[::-1], volume_name(path), modality or "unknown")
