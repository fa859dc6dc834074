"""Volume file readers: one function per format, and :func:`read_volume` to dispatch.

Every reader returns a :class:`renderer.volume.Volume` indexed ``[z, y, x]`` with spacing
``(dz, dy, dx)`` in mm, and raises :class:`VolumeError` (a ValueError) whose message names
the file and the problem.  The voxel limit is checked from the header *before* the voxel
data are read, so an oversized file costs no memory.

Formats
-------
NIfTI (``.nii``, ``.nii.gz``, ``.hdr``/``.img`` pairs; nibabel)
    Reoriented to nibabel's closest canonical orientation, RAS+: array x increases to
    the patient's Right, y to Anterior, z to Superior.  Spacing from the header's voxel
    sizes (pixdim), permuted with the axes.  ``scl_slope``/``scl_inter`` are applied
    (the result is float32 when they are non-trivial).  Modality ``unknown`` unless given.
NRRD (``.nrrd``, ``.nhdr`` + detached data; pynrrd)
    Spacing from the lengths of ``space directions``, else ``spacings``, else 1 mm.
    The array is kept in file order (NRRD's fastest axis becomes x).  A detached data
    file must lie in the header's own directory.  Modality ``unknown`` unless given.
DICOM (a directory holding exactly one series; pydicom)
    Slices sorted by their position along the slice normal, ``ImagePositionPatient .
    (row x column)``, never by file name or InstanceNumber.  RescaleSlope/Intercept are
    applied per slice (CT comes out in Hounsfield units).  Spacing: ``PixelSpacing`` in
    plane, the measured slice step along the normal.  x runs along the row direction
    (columns), y along the column direction (rows), z along the normal.  Modality from
    the Modality tag (``CT`` -> ``CT``, ``MR`` -> ``MRI``).  Rejected, with the problem
    named: mixed series, differing orientations / image sizes / pixel spacings, missing
    or duplicate slices, non-uniform or sheared stacks, multi-frame or colour images,
    compressed pixel data without an installed decoder, files that are not DICOM.
NumPy ``.npy``
    A 3-D array ``[z, y, x]``; no pickles.  Spacing 1 mm unless ``raw_spacing`` is given.
Raw
    Headerless voxels with explicit ``raw_shape`` (z, y, x), ``raw_dtype`` (numpy dtype
    string, e.g. ``"<u2"``, ``">i2"``, ``"float32"``) and ``raw_spacing`` (dz, dy, dx); the
    file size must match exactly.

Modules: one per format (``nifti``, ``nrrd``, ``dicom``, ``npy`` for .npy and raw), the shared
limit, error and checks in ``common``; :func:`read_volume` and :func:`sniff` here.
"""

from __future__ import annotations

import gzip
import struct
from pathlib import Path

from renderer.volume import Volume

from .common import DEFAULT_MAX_VOXELS, FORMATS, NIFTI_SUFFIXES, NRRD_SUFFIXES, RAW_SUFFIXES, VolumeError, check_max_voxels, volume_name
from .dicom import read_dicom_series
from .nifti import read_nifti
from .npy import read_npy, read_raw
from .nrrd import read_nrrd

__all__ = ["DEFAULT_MAX_VOXELS", "FORMATS", "VolumeError", "read_dicom_series", "read_nifti", "read_npy", "read_nrrd",
           "read_raw", "read_volume", "sniff", "volume_name"]


def _is_nifti_header(h: bytes) -> bool:
    if len(h) >= 348 and h[344:348] in (b"n+1\x00", b"ni1\x00"):
        return struct.unpack("<i", h[:4])[0] == 348 or struct.unpack(">i", h[:4])[0] == 348
    if len(h) >= 12 and h[4:8] in (b"n+2\x00", b"ni2\x00"):
        return struct.unpack("<i", h[:4])[0] == 540 or struct.unpack(">i", h[:4])[0] == 540
    return False


def sniff(path: str | Path) -> str | None:
    """The format of ``path`` from its content: nifti, nrrd, npy, dicom, dicom_file, or None."""
    p = Path(path)
    if p.is_dir():
        return "dicom"
    with open(p, "rb") as f:
        head = f.read(352)
    if head.startswith(b"\x93NUMPY"):
        return "npy"
    if head.startswith(b"NRRD"):
        return "nrrd"
    if len(head) >= 132 and head[128:132] == b"DICM":
        return "dicom_file"
    if _is_nifti_header(head):
        return "nifti"
    if head[:2] == b"\x1f\x8b":
        try:
            with gzip.open(p, "rb") as g:
                inner = g.read(352)
        except Exception:  # noqa: BLE001 - a broken gzip stream is "unknown content"
            return None
        if _is_nifti_header(inner):
            return "nifti"
    return None


def _by_extension(path: Path) -> str | None:
    low = path.name.lower()
    if low.endswith(NIFTI_SUFFIXES):
        return "nifti"
    if low.endswith(NRRD_SUFFIXES):
        return "nrrd"
    if low.endswith(".npy"):
        return "npy"
    if low.endswith(".dcm"):
        return "dicom_file"
    if low.endswith(RAW_SUFFIXES):
        return "raw"
    return None


def read_volume(
    path: str | Path,
    *,
    max_voxels: int = DEFAULT_MAX_VOXELS,
    raw_shape=None,
    raw_dtype=None,
    raw_spacing=None,
    modality: str | None = None,
) -> Volume:
    """Read any supported volume, dispatching by content (then extension).

    A directory is a DICOM series.  ``raw_shape``/``raw_dtype`` select the raw reader (all
    three raw parameters are then required); ``raw_spacing`` alone sets a ``.npy`` file's
    spacing.  ``modality`` overrides the file's own (NIfTI, NRRD, .npy and raw have none).
    """
    p = Path(path)
    label = p.name or str(p)
    max_voxels = check_max_voxels(max_voxels)
    if not p.exists():
        raise VolumeError(f"{label}: no such file or directory")
    if raw_shape is not None or raw_dtype is not None:
        missing = [n for n, v in (("raw_shape", raw_shape), ("raw_dtype", raw_dtype), ("raw_spacing", raw_spacing)) if v is None]
        if missing:
            raise VolumeError(f"{label}: a raw file needs raw_shape, raw_dtype and raw_spacing (missing: {', '.join(missing)})")
        if not p.is_file():
            raise VolumeError(f"{label}: a raw volume must be a file")
        return read_raw(p, shape=raw_shape, dtype=raw_dtype, spacing=raw_spacing, max_voxels=max_voxels, modality=modality)
    if p.is_dir():
        return read_dicom_series(p, max_voxels=max_voxels, modality=modality)
    if not p.is_file():
        raise VolumeError(f"{label}: not a regular file")
    if p.stat().st_size == 0:
        raise VolumeError(f"{label}: file is empty")
    fmt = sniff(p) or _by_extension(p)
    if raw_spacing is not None and fmt != "npy":
        raise VolumeError(f"{label}: raw_spacing applies only to .npy and raw files; {fmt or 'this'} files carry their own spacing")
    if fmt == "nifti":
        return read_nifti(p, max_voxels=max_voxels, modality=modality)
    if fmt == "nrrd":
        return read_nrrd(p, max_voxels=max_voxels, modality=modality)
    if fmt == "npy":
        return read_npy(p, max_voxels=max_voxels, spacing=raw_spacing, modality=modality)
    if fmt == "dicom_file":
        raise VolumeError(f"{label}: a single DICOM file; pass the directory that holds the whole series")
    if fmt == "raw":
        raise VolumeError(f"{label}: a raw file needs raw_shape, raw_dtype and raw_spacing")
    raise VolumeError(
        f"{label}: unsupported or unrecognised volume format; expected NIfTI (.nii, .nii.gz), NRRD (.nrrd, .nhdr), "
        "a DICOM series directory, .npy, or a raw file with raw_shape, raw_dtype and raw_spacing"
    )
