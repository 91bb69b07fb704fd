"""A map that records a depth correction corrects its RGB-D queries' points the same way."""

import numpy as np
import torch

from aceslam.artifact import build_artifact, parse, serialize
from aceslam.artifact.maps import SceneMap
from aceslam.config import HeadConfig
from aceslam.io.depth_correction import DepthCorrection
from aceslam.reloc.heads import build_head

SENSOR = DepthCorrection((0.02, -0.02, 0.1, 0.08, -0.05))  # the sensor's log depth scale over the image
UNDO = DepthCorrection(tuple(-c for c in SENSOR.coeffs))


def _scene_map(stats: dict) -> SceneMap:
    head = build_head(8, HeadConfig(hidden=16, grid=4))
    blob = serialize(build_artifact(head, "xfeat-dense", "0" * 64, 8, {"feature_scale": 0.5, **stats}), None)
    return SceneMap(parse(blob, None, allow_unsigned=True), torch.device("cpu"), seed=0)


def test_queries_are_corrected_as_the_map_was():
    rng = np.random.default_rng(0)
    xy, z = rng.uniform(-0.6, 0.6, (400, 2)), rng.uniform(2.0, 5.0, 400)
    world = torch.tensor(np.column_stack([xy * z[:, None], z]), dtype=torch.float32)  # camera at the origin
    desc = torch.randn(400, 8, generator=torch.Generator().manual_seed(0))
    sensed = SENSOR.apply(world)  # the query's depth, with the sensor's pattern
    errors = {}
    for name, stats in (("recorded", UNDO.to_stats()), ("none", {})):
        scene_map = _scene_map(stats)
        scene_map.head = lambda d: world[torch.cdist(d, desc).argmin(1)]  # a perfect map of this view
        r = scene_map.relocalize_points(desc, sensed)
        errors[name] = (r.inliers, float(np.linalg.norm(r.world_from_cam[:3, 3])) if r.success else np.inf)
    assert _scene_map(UNDO.to_stats()).depth_correction == UNDO and _scene_map({}).depth_correction is None
    assert errors["recorded"][0] == 400 and errors["recorded"][1] < 1e-3, errors
    assert errors["none"][0] < 400 and errors["none"][1] > 5 * errors["recorded"][1], errors
