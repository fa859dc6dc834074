"""NumPy ``.npy`` and headerless raw volumes; see the package docstring."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from renderer.view import check_spacing
from renderer.volume import Volume

from .common import DEFAULT_MAX_VOXELS, VolumeError, check_max_voxels, check_voxels, make_volume, volume_name


def read_npy(path: str | Path, *, max_voxels: int = DEFAULT_MAX_VOXELS, spacing=None, modality: str | None = None) -> Volume:
    """A 3-D ``.npy`` array [z, y, x] (no pickles); spacing 1 mm unless given."""
    path = Path(path)
    label = path.name
    max_voxels = check_max_voxels(max_voxels)
    fmt = np.lib.format
    try:
        with open(path, "rb") as f:
            version = fmt.read_magic(f)
            if version == (1, 0):
                shape, fortran, dtype = fmt.read_array_header_1_0(f)
            elif version == (2, 0):
                shape, fortran, dtype = fmt.read_array_header_2_0(f)
            else:
                shape, fortran, dtype = fmt._read_array_header(f, version)  # noqa: SLF001 (3.0 headers)
            offset = f.tell()
    except Exception as e:
        raise VolumeError(f"{label}: not a readable .npy file (truncated or corrupt header?): {e}") from None
    if dtype.hasobject:
        raise VolumeError(f"{label}: .npy holds Python objects (a pickle); only numeric arrays are accepted")
    if dtype.kind not in "uifb" or dtype.itemsize > 8 or dtype.subdtype is not None or dtype.names:
        raise VolumeError(f"{label}: .npy dtype {dtype} is not a scalar integer or float type")
    if len(shape) != 3:
        raise VolumeError(f"{label}: .npy array has shape {tuple(shape)}; expected 3-D [z, y, x]")
    check_voxels(label, shape, max_voxels)
    expected = math.prod(shape) * dtype.itemsize
    actual = path.stat().st_size - offset
    if actual < expected:
        raise VolumeError(f"{label}: truncated .npy file: {actual:,} data bytes, expected {expected:,} for shape {tuple(shape)} {dtype}")
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as e:
        raise VolumeError(f"{label}: cannot read .npy data: {e}") from None
    sp = (1.0, 1.0, 1.0) if spacing is None else _spacing(label, spacing)
    return make_volume(label, data, sp, volume_name(path), modality or "unknown")


def _spacing(label: str, spacing) -> tuple[float, float, float]:
    try:
        return check_spacing(spacing)
    except (TypeError, ValueError) as e:
        raise VolumeError(f"{label}: {e}") from None


def _raw_dtype(label: str, dtype) -> np.dtype:
    try:
        dt = np.dtype(dtype)
    except TypeError:
        raise VolumeError(f"{label}: raw dtype {dtype!r} is not a numpy dtype (e.g. 'uint8', '<u2', '>i2', 'float32')") from None
    if dt.kind not in "uif" or dt.itemsize > 8 or dt.names or dt.subdtype is not None:
        raise VolumeError(f"{label}: raw dtype {dt} is not a scalar integer or float type")
    return dt


def read_raw(
    path: str | Path,
    *,
    shape,
    dtype,
    spacing,
    max_voxels: int = DEFAULT_MAX_VOXELS,
    modality: str | None = None,
) -> Volume:
    """Headerless voxels, C order [z, y, x], with explicit shape, dtype and spacing."""
    path = Path(path)
    label = path.name
    max_voxels = check_max_voxels(max_voxels)
    try:
        shp = tuple(int(s) for s in shape)
        if any(int(s) != s for s in shape):
            raise ValueError
    except (TypeError, ValueError):
        raise VolumeError(f"{label}: raw shape must be three integers (z, y, x), got {shape!r}") from None
    if len(shp) != 3 or min(shp) < 1:
        raise VolumeError(f"{label}: raw shape must be three positive integers (z, y, x), got {shape!r}")
    dt = _raw_dtype(label, dtype)
    sp = _spacing(label, spacing)
    check_voxels(label, shp, max_voxels)
    expected = math.prod(shp) * dt.itemsize
    actual = path.stat().st_size
    if actual < expected:
        raise VolumeError(f"{label}: truncated raw file: {actual:,} bytes, expected {expected:,} for shape {shp} {dt}")
    if actual > expected:
        raise VolumeError(
            f"{label}: raw file has {actual:,} bytes but shape {shp} {dt} needs {expected:,}: shape or dtype do not match the file"
        )
    data = np.fromfile(path, dtype=dt, count=math.prod(shp)).reshape(shp)
    return make_volume(label, data, sp, volume_name(path), modality or "unknown")
