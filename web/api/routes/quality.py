"""GET /api/v1/quality/{volume}?scene: the calibration table quality=auto chooses from.

The query takes the scene fields of a render (mode, tf, shading, gradient, ka, kd, ks,
shininess, window_center/window_width); the view and the knobs the calibration varies
(filter, classification, sampling, ert, octree_threshold) are not part of a scene.  The
first request for a scene calibrates it on a render worker (seconds: 10 candidate settings
x PERMWEB_CALIBRATION_ANGLES x PERMWEB_CALIBRATION_FRAMES renders plus the references);
later ones answer the render server's cached table (``cached: true``).  Each point is a
setting with its measured ``ms`` (median on this machine) and ``error`` (RMS of
premultiplied RGBA against the trilinear / post / sampling-2 reference, 0..1);
``frontier`` lists the Pareto-optimal labels from fastest to most accurate.
"""

from __future__ import annotations

from fastapi import APIRouter

from web.api.deps import ClientDep, QueryModelRoute, QueryOf
from web.errors import field_error, unprocessable
from web.models import SceneQuery

router = APIRouter(tags=["quality"], route_class=QueryModelRoute)


@router.get("/quality/{volume}", summary="Calibration table of a volume for a scene (quality=auto chooses from it)",
            responses={404: {"description": "unknown volume"}, 422: {"description": "a scene parameter is invalid"},
                       503: {"description": "render server unreachable or busy"}})
async def quality_table(volume: str, q: QueryOf(SceneQuery), client: ClientDep):
    cross = q.cross_field_errors("query")
    if cross:
        return unprocessable([field_error(f, msg, where="query") for f, msg in cross])
    return await client.quality(volume, q.scene_params())
