"""What every reader shares: the voxel limit, the error, a volume's name, the checks, and
the construction of the Volume (native byte order, C order, the reader's message on failure)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from renderer.volume import Volume

#: Default voxel limit (512 Mi voxels: a 512 x 512 x 2048 CT; 1 GiB as uint16).  Callers pass their configured limit.
DEFAULT_MAX_VOXELS = 1 << 29

FORMATS = ("nifti", "nrrd", "dicom", "npy", "raw")

NIFTI_SUFFIXES = (".nii", ".nii.gz", ".hdr", ".img", ".img.gz", ".hdr.gz")
NRRD_SUFFIXES = (".nrrd", ".nhdr")
RAW_SUFFIXES = (".raw", ".bin", ".dat", ".vol")
NAME_SUFFIXES = (".nii.gz", ".img.gz", ".hdr.gz", ".raw.gz", ".nii", ".hdr", ".img", ".nrrd", ".nhdr", ".npy", ".raw", ".bin", ".dat", ".vol", ".dcm")


class VolumeError(ValueError):
    """A volume file that cannot be used; the message names the file and the problem."""


def volume_name(path: str | Path) -> str:
    """The file name without its format suffix ('head.nii.gz' -> 'head')."""
    name = Path(path).name
    low = name.lower()
    for suf in NAME_SUFFIXES:
        if low.endswith(suf) and len(name) > len(suf):
            return name[: -len(suf)]
    return Path(name).stem or name


def check_max_voxels(max_voxels) -> int:
    if isinstance(max_voxels, bool) or not isinstance(max_voxels, (int, np.integer)) or max_voxels < 1:
        raise ValueError(f"max_voxels must be a positive integer, got {max_voxels!r}")
    return int(max_voxels)


def check_voxels(label: str, shape, max_voxels: int) -> None:
    n = math.prod(int(s) for s in shape)
    if n > max_voxels:
        dims = " x ".join(str(int(s)) for s in shape)
        raise VolumeError(f"{label}: volume of {dims} = {n:,} voxels exceeds the limit of {max_voxels:,} voxels")


def native(a: np.ndarray) -> np.ndarray:
    """Native byte order, C-contiguous."""
    if not a.dtype.isnative:
        a = a.astype(a.dtype.newbyteorder("="))
    return np.ascontiguousarray(a)


def make_volume(label: str, data: np.ndarray, spacing, name: str, modality: str) -> Volume:
    if data.dtype.kind == "b":
        data = data.astype(np.uint8)
    try:
        return Volume(native(data), tuple(float(s) for s in spacing), name=name, modality=modality)
    except ValueError as e:
        raise VolumeError(f"{label}: {e}") from None
