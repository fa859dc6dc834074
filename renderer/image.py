"""Image output: float RGBA render -> 8-bit picture -> PNG (imagecodecs) / GIF (Pillow)
bytes, or .npy.

Renders are premultiplied RGBA; shown over black their RGB is the picture.  Grey renders
(every pixel r == g == b) become 8-bit greyscale, and their GIF uses an exact 256-grey
palette, so no grey level is lost; colour GIFs use Pillow's adaptive (median cut) palette.
PNG is lossless either way.  Colour pictures are written by fpng (one fixed row filter and
its own fast deflate, about a tenth of libpng's time at zlib's fastest level; it writes 3 or
4 channels only); grey ones by imagecodecs (libpng) with zlib's fastest level, its
run-length strategy and the "sub" row filter, which keeps them one channel (a third of the
bytes fpng would write for them as RGB, in about the same time).  Pillow's own encoder
tries every row filter per row, which made it the larger half of the service's time
besides the render (docs/performance.md, sixth and twelfth rounds).
"""

from __future__ import annotations

import io

import fpng
import imagecodecs
import numpy as np
from PIL import Image

from ._kernels import quantise, quantise_ref

FORMATS = ("png", "gif", "npy")
MAX_SIZE = 2048


def to_uint8(rgba: np.ndarray, grey: bool | None = None) -> np.ndarray:
    """[rows, cols, 4] float in [0, 1] -> uint8 [rows, cols] (grey) or [rows, cols, 3]:
    each channel clipped to [0, 1], times 255, rounded half to even.  A float32 render as the
    pipeline returns it (C-contiguous, writable: the one array type the worker's warm-up
    compiles) goes through the kernel :mod:`renderer._kernels.quantise`; anything else
    through its numpy twin, which gives the same bytes without compiling another type."""
    if grey is None:
        rgb = np.clip(rgba[..., :3], 0.0, 1.0)
        grey = bool(np.all(rgb[..., 0] == rgb[..., 1]) and np.all(rgb[..., 1] == rgb[..., 2]))
    out = np.empty(rgba.shape[:2] + (1 if grey else 3,), dtype=np.uint8)
    fast = (rgba.dtype == np.float32 and rgba.ndim == 3 and rgba.shape[2] >= 3
            and rgba.flags.c_contiguous and rgba.flags.writeable)
    (quantise if fast else quantise_ref).quantise(rgba, out)
    return out[..., 0] if grey else out


def to_pil(rgba: np.ndarray, size: int | None = None, grey: bool | None = None) -> Image.Image:
    """The picture, optionally scaled so its longer side is ``size`` pixels (Lanczos)."""
    img = Image.fromarray(to_uint8(rgba, grey))
    if size is not None:
        if not (isinstance(size, int) and 16 <= size <= MAX_SIZE):
            raise ValueError(f"size must be an integer in [16, {MAX_SIZE}], got {size!r}")
        w, h = img.size
        scale = size / max(w, h)
        img = img.resize((max(1, round(w * scale)), max(1, round(h * scale))), Image.Resampling.LANCZOS)
    return img


_GREY_PALETTE = [v for g in range(256) for v in (g, g, g)]


def encode(rgba: np.ndarray, fmt: str = "png", size: int | None = None, grey: bool | None = None) -> bytes:
    """Encode a render as PNG, GIF or NPY (float32 RGBA, rows = screen y) bytes."""
    if fmt not in FORMATS:
        raise ValueError(f"format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    if fmt == "npy":
        buf = io.BytesIO()
        arr = rgba.astype(np.float32)
        if size is not None:
            raise ValueError("size applies to png and gif only; npy is the native render")
        np.save(buf, arr)
        return buf.getvalue()
    img = to_pil(rgba, size, grey)
    if fmt == "png":
        a = np.asarray(img)
        if img.mode == "RGB":
            return fpng.from_ndarray(a)
        png = imagecodecs.PNG
        # imagecodecs sizes its output from the pixels alone; a picture one or two pixels
        # wide has as many filter bytes as pixels, and noise does not deflate, so it
        # overflowed ("output stream too small").  The rows with their filter bytes, plus
        # the stored blocks' and chunks' overhead, bound any deflate output.
        raw = a.shape[0] * (a.shape[1] + 1)
        return imagecodecs.png_encode(a, level=png.COMPRESSION.SPEED, strategy=png.STRATEGY.RLE,
                                      filter=png.FILTER.SUB, out=raw + raw // 256 + 1024)
    buf = io.BytesIO()
    if img.mode == "L":
        p = Image.frombytes("P", img.size, img.tobytes())
        p.putpalette(_GREY_PALETTE)
        p.save(buf, format="GIF")
    else:
        img.quantize(colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE).save(buf, format="GIF")
    return buf.getvalue()


def media_type(fmt: str) -> str:
    return {"png": "image/png", "gif": "image/gif", "npy": "application/octet-stream"}[fmt]
