"""PPS step 3: Blinn-Phong shading with a headlight, on object-space gradients.

The light sits at the viewer: in object coordinates it points along ``R^T (0, 0, -1)``.
Normals are ``N = -grad f / |grad f|`` (pointing out of dense material), lit two-sided
(|N . L|), as is usual for medical data where the gradient sign depends on the tissue:
``colour' = min(colour * (ka + kd |N.L|) + ks |N.L|^shininess, 1)``; where the gradient
vanishes the voxel gets ``ka + kd`` and no highlight.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._kernels import pps
from ._kernels import pps_ref


@dataclass(frozen=True)
class Lighting:
    """Blinn-Phong coefficients: ambient, diffuse, specular (each in [0, 1]) and the
    specular exponent in [1, 256]; bounds from :data:`renderer.params.PARAM_RANGES`."""

    ka: float = 0.3
    kd: float = 0.6
    ks: float = 0.3
    shininess: float = 20.0

    def __post_init__(self) -> None:
        from .params import check_range  # params imports this module

        for n in ("ka", "kd", "ks", "shininess"):
            check_range(n, getattr(self, n))


def headlight(R: np.ndarray) -> np.ndarray:
    """Unit vector towards the viewer, in object (x, y, z) coordinates."""
    return np.ascontiguousarray(R.T @ np.array([0.0, 0.0, -1.0]))


def shade(classified: np.ndarray, grad: np.ndarray, light: np.ndarray, lighting: Lighting, backend: str = "numba"):
    """Shaded copy of a pre-classified volume (premultiplied colours stay <= alpha)."""
    out = np.empty_like(classified)
    (pps if backend == "numba" else pps_ref).shade(
        classified, grad, light, lighting.ka, lighting.kd, lighting.ks, lighting.shininess, out
    )
    return out
