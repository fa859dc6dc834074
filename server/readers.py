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
"""

from __future__ import annotations

import contextlib
import gzip
import math
import struct
from pathlib import Path

import numpy as np

from renderer.view import check_spacing
from renderer.volume import Volume

#: Default voxel limit (64 Mi voxels, e.g. 512 x 512 x 256).  Callers pass their configured limit.
DEFAULT_MAX_VOXELS = 1 << 26

FORMATS = ("nifti", "nrrd", "dicom", "npy", "raw")

_NIFTI_SUFFIXES = (".nii", ".nii.gz", ".hdr", ".img", ".img.gz", ".hdr.gz")
_NRRD_SUFFIXES = (".nrrd", ".nhdr")
_RAW_SUFFIXES = (".raw", ".bin", ".dat", ".vol")
_NAME_SUFFIXES = (".nii.gz", ".img.gz", ".hdr.gz", ".raw.gz", ".nii", ".hdr", ".img", ".nrrd", ".nhdr", ".npy", ".raw", ".bin", ".dat", ".vol", ".dcm")


class VolumeError(ValueError):
    """A volume file that cannot be used; the message names the file and the problem."""


# ------------------------------------------------------------------------------------------
# helpers
# ------------------------------------------------------------------------------------------


def volume_name(path: str | Path) -> str:
    """The file name without its format suffix ('head.nii.gz' -> 'head')."""
    name = Path(path).name
    low = name.lower()
    for suf in _NAME_SUFFIXES:
        if low.endswith(suf) and len(name) > len(suf):
            return name[: -len(suf)]
    return Path(name).stem or name


def _check_max_voxels(max_voxels) -> int:
    if isinstance(max_voxels, bool) or not isinstance(max_voxels, (int, np.integer)) or max_voxels < 1:
        raise ValueError(f"max_voxels must be a positive integer, got {max_voxels!r}")
    return int(max_voxels)


def _check_voxels(label: str, shape, max_voxels: int) -> None:
    n = math.prod(int(s) for s in shape)
    if n > max_voxels:
        dims = " x ".join(str(int(s)) for s in shape)
        raise VolumeError(f"{label}: volume of {dims} = {n:,} voxels exceeds the limit of {max_voxels:,} voxels")


def _native(a: np.ndarray) -> np.ndarray:
    """Native byte order, C-contiguous."""
    if not a.dtype.isnative:
        a = a.astype(a.dtype.newbyteorder("="))
    return np.ascontiguousarray(a)


def _make_volume(label: str, data: np.ndarray, spacing, name: str, modality: str) -> Volume:
    if data.dtype.kind == "b":
        data = data.astype(np.uint8)
    try:
        return Volume(_native(data), tuple(float(s) for s in spacing), name=name, modality=modality)
    except ValueError as e:
        raise VolumeError(f"{label}: {e}") from None


def _dicom_modality(tag: str | None) -> str:
    t = (tag or "").strip().upper()
    if not t:
        return "unknown"
    return {"CT": "CT", "MR": "MRI"}.get(t, t)


# ------------------------------------------------------------------------------------------
# NIfTI
# ------------------------------------------------------------------------------------------


def read_nifti(path: str | Path, *, max_voxels: int = DEFAULT_MAX_VOXELS, modality: str | None = None) -> Volume:
    """NIfTI-1/2 (.nii, .nii.gz, .hdr/.img) -> RAS+ canonical Volume with scaling applied."""
    import nibabel as nib  # noqa: PLC0415

    path = Path(path)
    label = path.name
    max_voxels = _check_max_voxels(max_voxels)
    with contextlib.ExitStack() as stack:
        try:
            if path.name.lower().endswith(_NIFTI_SUFFIXES):
                img = nib.load(str(path))
            else:  # NIfTI content under another name: nibabel goes by the extension, so open it ourselves
                with open(path, "rb") as f:
                    gz = f.read(2) == b"\x1f\x8b"
                fobj = stack.enter_context(gzip.open(path, "rb") if gz else open(path, "rb"))
                hdr = fobj.read(348)
                fobj.seek(0)
                if hdr[344:348] == b"ni1\x00":
                    raise VolumeError(f"{label}: a NIfTI header of a .hdr/.img pair; name the files .hdr and .img")
                sizeof_hdr = hdr[:4]
                klass = nib.Nifti2Image if 540 in struct.unpack("<i", sizeof_hdr) + struct.unpack(">i", sizeof_hdr) else nib.Nifti1Image
                holder = nib.FileHolder(filename=str(path), fileobj=fobj)
                img = klass.from_file_map({"image": holder, "header": holder})
        except VolumeError:
            raise
        except Exception as e:  # nibabel raises many types for bad headers
            raise VolumeError(f"{label}: not a readable NIfTI file (truncated or corrupt header?): {e}") from None
        return _nifti_volume(nib, img, path, label, max_voxels, modality)


def _nifti_volume(nib, img, path: Path, label: str, max_voxels: int, modality: str | None) -> Volume:
    if not isinstance(img, (nib.Nifti1Image, nib.Nifti2Image, nib.Nifti1Pair, nib.Nifti2Pair)):
        raise VolumeError(f"{label}: {type(img).__name__} is not a NIfTI image")
    shape = tuple(int(s) for s in img.shape)
    if len(shape) > 3 and all(s == 1 for s in shape[3:]):
        img = nib.squeeze_image(img)
        shape = tuple(int(s) for s in img.shape)
    if len(shape) != 3:
        extra = f" ({shape[3]} volumes along the 4th axis; extract one first)" if len(shape) == 4 else ""
        raise VolumeError(f"{label}: NIfTI image has shape {shape}; expected a 3-D volume{extra}")
    if min(shape) < 1:
        raise VolumeError(f"{label}: NIfTI image is empty, shape {shape}")
    _check_voxels(label, shape, max_voxels)
    try:
        canon = nib.as_closest_canonical(img)
    except Exception as e:
        raise VolumeError(f"{label}: cannot reorient the NIfTI image (degenerate affine?): {e}") from None
    zooms = tuple(float(z) for z in canon.header.get_zooms()[:3])
    if not all(math.isfinite(z) and z > 0 for z in zooms):
        raise VolumeError(f"{label}: NIfTI voxel sizes (pixdim) must be positive, got {zooms}")
    proxy = canon.dataobj
    slope = getattr(proxy, "slope", 1.0)
    inter = getattr(proxy, "inter", 0.0)
    try:
        if slope == 1.0 and inter == 0.0:
            data = np.asanyarray(proxy)
        else:
            data = canon.get_fdata(dtype=np.float32)
    except Exception as e:
        raise VolumeError(f"{label}: cannot read the NIfTI voxel data (truncated file?): {e}") from None
    data = np.asarray(data)
    if data.dtype.kind not in "uifb":
        raise VolumeError(f"{label}: NIfTI data type {data.dtype} is not a scalar integer or float type")
    # canonical array axes are (x=R, y=A, z=S); the renderer wants [z, y, x]
    data = data.transpose(2, 1, 0)
    spacing_zyx = zooms[::-1]
    return _make_volume(label, data, spacing_zyx, volume_name(path), modality or "unknown")


# ------------------------------------------------------------------------------------------
# NRRD
# ------------------------------------------------------------------------------------------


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
    max_voxels = _check_max_voxels(max_voxels)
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
    _check_voxels(label, sizes[::-1], max_voxels)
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
    return _make_volume(label, data, spacing_xyz[::-1], volume_name(path), modality or "unknown")


# ------------------------------------------------------------------------------------------
# DICOM
# ------------------------------------------------------------------------------------------


def _floats(ds, keyword: str, n: int, label: str) -> np.ndarray:
    val = ds.get(keyword)
    if val is None:
        raise VolumeError(f"{label}: {keyword} is missing; cannot place the slice")
    try:
        v = np.array([float(x) for x in val], dtype=np.float64)
    except (TypeError, ValueError):
        raise VolumeError(f"{label}: {keyword} is not numeric: {val!r}") from None
    if v.shape != (n,) or not np.isfinite(v).all():
        raise VolumeError(f"{label}: {keyword} must be {n} finite numbers, got {val!r}")
    return v


def _check_decoder(dirlabel: str, fname: str, ts) -> None:
    from pydicom.pixels import get_decoder  # noqa: PLC0415

    if not ts.is_compressed:
        return
    try:
        dec = get_decoder(ts)
    except NotImplementedError:
        raise VolumeError(
            f"{dirlabel}: {fname} has compressed pixel data in transfer syntax {ts.name} ({ts}), "
            "which pydicom cannot decode"
        ) from None
    if not dec.is_available:
        missing = "; ".join(getattr(dec, "missing_dependencies", []) or [])
        raise VolumeError(
            f"{dirlabel}: {fname} has compressed pixel data in transfer syntax {ts.name} ({ts}) "
            f"and no decoder for it is installed" + (f" (install one of: {missing})" if missing else "")
        )


def read_dicom_series(path: str | Path, *, max_voxels: int = DEFAULT_MAX_VOXELS, modality: str | None = None) -> Volume:
    """A directory holding exactly one DICOM series -> Volume (rescaled, sorted along the normal)."""
    import pydicom  # noqa: PLC0415
    from pydicom.errors import InvalidDicomError  # noqa: PLC0415
    from pydicom.uid import ImplicitVRLittleEndian  # noqa: PLC0415

    d = Path(path)
    dl = d.name or str(d)
    max_voxels = _check_max_voxels(max_voxels)
    if not d.is_dir():
        raise VolumeError(f"{dl}: a DICOM series is read from a directory holding its files")
    files = sorted(p for p in d.iterdir() if p.is_file() and not p.name.startswith(".") and p.name.upper() != "DICOMDIR")
    if not files:
        raise VolumeError(f"{dl}: directory holds no DICOM files")

    # ---- pass 1: headers only
    heads = []
    for f in files:
        try:
            ds = pydicom.dcmread(str(f), stop_before_pixels=True)
        except InvalidDicomError:
            raise VolumeError(f"{dl}: {f.name} is not a DICOM file; the directory must hold one DICOM series and nothing else") from None
        except Exception as e:
            raise VolumeError(f"{dl}: {f.name} is not a readable DICOM file (truncated?): {e}") from None
        heads.append((f, ds))

    series: dict[str, list[str]] = {}
    for f, ds in heads:
        series.setdefault(str(ds.get("SeriesInstanceUID", "") or "(none)"), []).append(f.name)
    if len(series) > 1:
        parts = ", ".join(f"{uid} ({len(names)} files)" for uid, names in series.items())
        raise VolumeError(f"{dl}: mixed series: the directory holds {len(series)} DICOM series ({parts}); put one series per directory")

    f0, ds0 = heads[0]
    rows, cols = int(ds0.get("Rows", 0) or 0), int(ds0.get("Columns", 0) or 0)
    if rows < 1 or cols < 1:
        raise VolumeError(f"{dl}: {f0.name} has no image (Rows={rows}, Columns={cols})")
    iop0 = _floats(ds0, "ImageOrientationPatient", 6, f"{dl}: {f0.name}")
    ps0 = _floats(ds0, "PixelSpacing", 2, f"{dl}: {f0.name}")
    if not (ps0 > 0).all():
        raise VolumeError(f"{dl}: {f0.name} PixelSpacing must be positive, got {list(ps0)}")
    positions = []
    for f, ds in heads:
        lab = f"{dl}: {f.name}"
        nframes = int(ds.get("NumberOfFrames", 1) or 1)
        if nframes != 1:
            raise VolumeError(f"{lab}: multi-frame image ({nframes} frames) is not supported; expected one slice per file")
        spp = int(ds.get("SamplesPerPixel", 1) or 1)
        if spp != 1:
            raise VolumeError(f"{lab}: {spp} samples per pixel (colour); expected a greyscale image")
        r, c = int(ds.get("Rows", 0) or 0), int(ds.get("Columns", 0) or 0)
        if (r, c) != (rows, cols):
            raise VolumeError(f"{dl}: differing image sizes: {f.name} is {r} x {c}, {f0.name} is {rows} x {cols}")
        iop = _floats(ds, "ImageOrientationPatient", 6, lab)
        if np.abs(iop - iop0).max() > 1e-4:
            raise VolumeError(
                f"{dl}: differing orientations: {f.name} has ImageOrientationPatient {list(iop)}, "
                f"{f0.name} has {list(iop0)}"
            )
        ps = _floats(ds, "PixelSpacing", 2, lab)
        if np.abs(ps - ps0).max() > 1e-4 * ps0.max():
            raise VolumeError(f"{dl}: differing pixel spacings: {f.name} has {list(ps)}, {f0.name} has {list(ps0)}")
        positions.append(_floats(ds, "ImagePositionPatient", 3, lab))
        ts = getattr(getattr(ds, "file_meta", None), "TransferSyntaxUID", None) or ImplicitVRLittleEndian
        _check_decoder(dl, f.name, ts)

    row_dir, col_dir = iop0[:3], iop0[3:]
    if abs(np.linalg.norm(row_dir) - 1) > 1e-3 or abs(np.linalg.norm(col_dir) - 1) > 1e-3 or abs(row_dir @ col_dir) > 1e-3:
        raise VolumeError(f"{dl}: ImageOrientationPatient {list(iop0)} is not two orthogonal unit vectors")
    normal = np.cross(row_dir, col_dir)
    pos = np.array(positions)
    along = pos @ normal
    order = np.argsort(along, kind="stable")
    along = along[order]
    heads = [heads[i] for i in order]
    pos = pos[order]
    n = len(heads)
    _check_voxels(dl, (n, rows, cols), max_voxels)

    # in-plane offsets must not drift (sheared stack, e.g. gantry tilt)
    inplane = np.stack([(pos - pos[0]) @ row_dir, (pos - pos[0]) @ col_dir], axis=1)
    drift = np.abs(inplane).max(axis=0) / ps0[::-1]  # in pixels: row dir <-> column spacing
    if n > 1 and drift.max() > 0.5:
        raise VolumeError(
            f"{dl}: slices are not stacked along the slice normal (in-plane offset up to {drift.max():.2f} pixels; "
            "gantry tilt or sheared stack is not supported)"
        )

    if n == 1:
        dz = float(ds0.get("SpacingBetweenSlices", 0) or ds0.get("SliceThickness", 0) or 1.0)
    else:
        gaps = np.diff(along)
        dup = int(np.argmin(gaps))
        if gaps[dup] < 1e-3:
            raise VolumeError(
                f"{dl}: duplicate slice position {along[dup]:.3f} mm along the normal "
                f"({heads[dup][0].name} and {heads[dup + 1][0].name})"
            )
        step = float(np.median(gaps))
        for i, g in enumerate(gaps):
            k = g / step
            if abs(k - 1.0) > 0.05:
                if k > 1.5 and abs(k - round(k)) < 0.1:
                    miss = int(round(k)) - 1
                    raise VolumeError(
                        f"{dl}: missing slices: {miss} slice(s) missing between positions {along[i]:.3f} and "
                        f"{along[i + 1]:.3f} mm ({heads[i][0].name} and {heads[i + 1][0].name}; slice step {step:.3f} mm)"
                    )
                raise VolumeError(
                    f"{dl}: non-uniform slice spacing: gap of {g:.3f} mm between {heads[i][0].name} and "
                    f"{heads[i + 1][0].name}, the median step is {step:.3f} mm"
                )
        dz = float((along[-1] - along[0]) / (n - 1))

    # ---- pass 2: pixel data
    raws, slopes, inters = [], [], []
    for f, _ in heads:
        lab = f"{dl}: {f.name}"
        try:
            ds = pydicom.dcmread(str(f))
        except Exception as e:
            raise VolumeError(f"{lab}: cannot read DICOM file (truncated?): {e}") from None
        ts = getattr(getattr(ds, "file_meta", None), "TransferSyntaxUID", None) or ImplicitVRLittleEndian
        if "PixelData" not in ds:
            raise VolumeError(f"{lab}: has no pixel data")
        try:
            arr = np.asarray(ds.pixel_array)
        except Exception as e:
            raise VolumeError(f"{lab}: cannot decode pixel data (transfer syntax {ts.name}, {ts}): {e}") from None
        if arr.shape != (rows, cols):
            raise VolumeError(f"{lab}: pixel data shape {arr.shape} does not match Rows x Columns {rows} x {cols}")
        raws.append(arr)
        slope, inter = ds.get("RescaleSlope"), ds.get("RescaleIntercept")
        try:
            slopes.append(1.0 if slope is None or slope == "" else float(slope))
            inters.append(0.0 if inter is None or inter == "" else float(inter))
        except (TypeError, ValueError):
            raise VolumeError(f"{lab}: RescaleSlope/RescaleIntercept are not numeric") from None

    stack = np.stack(raws)
    slopes_a, inters_a = np.array(slopes), np.array(inters)
    if not (np.isfinite(slopes_a).all() and np.isfinite(inters_a).all()):
        raise VolumeError(f"{dl}: RescaleSlope/RescaleIntercept must be finite")
    if stack.dtype.kind in "ui" and (slopes_a == 1.0).all() and (inters_a == np.round(inters_a)).all():
        if (inters_a == 0).all():
            data = stack
        else:
            v = stack.astype(np.int64) + inters_a.astype(np.int64)[:, None, None]
            lo, hi = int(v.min()), int(v.max())
            for dt in (np.int16, np.int32):
                if np.iinfo(dt).min <= lo and hi <= np.iinfo(dt).max:
                    break
            data = v.astype(dt)
    else:
        data = (stack.astype(np.float64) * slopes_a[:, None, None] + inters_a[:, None, None]).astype(np.float32)
    mod = modality or _dicom_modality(ds0.get("Modality"))
    return _make_volume(dl, data, (dz, float(ps0[0]), float(ps0[1])), d.name, mod)


# ------------------------------------------------------------------------------------------
# NumPy and raw
# ------------------------------------------------------------------------------------------


def read_npy(path: str | Path, *, max_voxels: int = DEFAULT_MAX_VOXELS, spacing=None, modality: str | None = None) -> Volume:
    """A 3-D ``.npy`` array [z, y, x] (no pickles); spacing 1 mm unless given."""
    path = Path(path)
    label = path.name
    max_voxels = _check_max_voxels(max_voxels)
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
    _check_voxels(label, shape, max_voxels)
    expected = math.prod(shape) * dtype.itemsize
    actual = path.stat().st_size - offset
    if actual < expected:
        raise VolumeError(f"{label}: truncated .npy file: {actual:,} data bytes, expected {expected:,} for shape {tuple(shape)} {dtype}")
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as e:
        raise VolumeError(f"{label}: cannot read .npy data: {e}") from None
    sp = (1.0, 1.0, 1.0) if spacing is None else _spacing(label, spacing)
    return _make_volume(label, data, sp, volume_name(path), modality or "unknown")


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
    max_voxels = _check_max_voxels(max_voxels)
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
    _check_voxels(label, shp, max_voxels)
    expected = math.prod(shp) * dt.itemsize
    actual = path.stat().st_size
    if actual < expected:
        raise VolumeError(f"{label}: truncated raw file: {actual:,} bytes, expected {expected:,} for shape {shp} {dt}")
    if actual > expected:
        raise VolumeError(
            f"{label}: raw file has {actual:,} bytes but shape {shp} {dt} needs {expected:,}: shape or dtype do not match the file"
        )
    data = np.fromfile(path, dtype=dt, count=math.prod(shp)).reshape(shp)
    return _make_volume(label, data, sp, volume_name(path), modality or "unknown")


# ------------------------------------------------------------------------------------------
# dispatch
# ------------------------------------------------------------------------------------------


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
    if low.endswith(_NIFTI_SUFFIXES):
        return "nifti"
    if low.endswith(_NRRD_SUFFIXES):
        return "nrrd"
    if low.endswith(".npy"):
        return "npy"
    if low.endswith(".dcm"):
        return "dicom_file"
    if low.endswith(_RAW_SUFFIXES):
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
    max_voxels = _check_max_voxels(max_voxels)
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
