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
    ka: float = 0.3
    kd: float = 0.6
    ks: float = 0.3
    shininess: float = 20.0

    def __post_init__(self) -> None:
        for n in ("ka", "kd", "ks"):
            v = getattr(self, n)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{n} must be in [0, 1], got {v}")
        if not 1.0 <= self.shininess <= 256.0:
            raise ValueError(f"shininess must be in [1, 256], got {self.shininess}")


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
