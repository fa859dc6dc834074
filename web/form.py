"""The form's words: labels, placeholders, and the fields of the advanced section.

web/pages.py builds the form from them. The labels are also the API's field descriptions
(web/models.py), so each parameter is named once for both.
"""

from __future__ import annotations

#: Human labels for the form; optional (a field without one shows its name).
LABELS = {
    "rx": "rotate x (deg)", "ry": "rotate y (deg)", "rz": "rotate z (deg)",
    "mode": "projection mode", "filter": "reconstruction filter", "classification": "classification order",
    "tf": "transfer function", "shading": "shading", "gradient": "gradient operator",
    "ka": "ambient ka", "kd": "diffuse kd", "ks": "specular ks", "shininess": "shininess",
    "ert": "early ray termination opacity", "sampling": "samples per voxel",
    "octree_threshold": "octree threshold", "zoom": "zoom (1 = the volume fills the picture)",
    "fit": "framing (extent: the volume at this view; sphere: its bounding sphere, same for every view)", "volume": "volume", "size": "image size (px)", "format": "format",
    "window_center": "window center (data units)", "window_width": "window width (data units)",
    "quality": "quality (auto: best within the budget)", "budget_ms": "frame budget (ms)",
}
#: Placeholders of number inputs whose default is "not set".
PLACEHOLDERS = {"size": "native", "window_center": "off", "window_width": "off", "budget_ms": "ms, for auto"}
#: Fields the form tucks into an "advanced" section (everything else is shown).
ADVANCED = frozenset({"gradient", "ka", "kd", "ks", "shininess", "ert", "sampling", "fit"})
