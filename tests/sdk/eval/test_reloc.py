"""Relocalization judging: one alignment from the keyframes, failures are misses, wrong poses are counted."""

import numpy as np

from aceslam.eval.reloc import QueryOutcome, evaluate_queries, map_to_reference
from aceslam.geometry import invert_pose
from aceslam.io.trajectory import Trajectory


def _pose(rz_deg: float, t) -> np.ndarray:
    a = np.radians(rz_deg)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    T[:3, 3] = t
    return T


def _trajectory(n: int) -> Trajectory:
    stamps = np.arange(n) / 30.0
    return Trajectory(stamps, np.stack([_pose(3.0 * i, [0.1 * i, 0.02 * i, 0.0]) for i in range(n)]))


def test_alignment_comes_from_the_keyframes_not_from_the_queries():
    gt = _trajectory(30)
    ref_from_map = _pose(40.0, [1.0, -2.0, 0.5])
    map_from_ref = invert_pose(ref_from_map)
    keyframes = Trajectory(gt.timestamps_F[::3], np.einsum("ij,fjk->fik", map_from_ref, gt.world_from_cam_F44[::3]))
    T = map_to_reference(gt, keyframes)
    assert np.allclose(T, ref_from_map, atol=1e-9)

    queries = []
    for i in (1, 4, 7, 10):  # exact, 3 cm off, failed, 40 cm off (a wrong pose)
        pose = map_from_ref @ gt.world_from_cam_F44[i]
        off = {4: 0.03, 10: 0.40}.get(i, 0.0)
        pose = pose @ _pose(0.0, [off, 0.0, 0.0])
        queries.append(QueryOutcome(float(gt.timestamps_F[i]), i != 7, pose, 50, 0.5, 0.01))
    ev = evaluate_queries(gt, T, queries)
    assert np.allclose(ev.trans_err_m_Q[[0, 1, 3]], [0.0, 0.03, 0.40], atol=1e-9) and np.isinf(ev.trans_err_m_Q[2])
    s = ev.summary()
    assert s["queries"] == 4 and s["returned"] == 3 and s["wrong_returned"] == 1
    assert s["recall_5cm_5deg"] == 0.5 and np.isclose(s["precision_25cm_10deg"], 2 / 3)
    # the 40 cm query would not move the alignment: it is fitted on the keyframes only
    assert np.isclose(s["median_trans_err_m"], (0.03 + 0.40) / 2)


def test_queries_without_ground_truth_are_left_out():
    gt = _trajectory(10)
    ev = evaluate_queries(gt, np.eye(4), [QueryOutcome(99.0, True, np.eye(4), 50, 0.5, 0.01)])
    assert ev.queries == 0 and ev.no_ground_truth == 1 and ev.summary()["returned"] == 0
