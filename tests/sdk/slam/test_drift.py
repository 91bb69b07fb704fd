"""The live pose graph: built keyframe by keyframe within a bounded number of edges per call, it
removes tracking's drift from the emitted poses while the map's poses stay as tracked."""

import time
from dataclasses import replace

import numpy as np
import pytest
from drifted import drift

from aceslam.config import BackendConfig, RansacConfig, SlamConfig
from aceslam.errors import ConfigError
from aceslam.presets import PRESETS, preset_config
from aceslam.slam.backend import PoseGraphBackend
from aceslam.slam.drift import LiveGraph
from aceslam.slam.drift_worker import LiveGraphProcess
from aceslam.slam.frames import Keyframe
from aceslam.slam.system import AceSlam

CONFIG = BackendConfig(live=True, live_interval_s=0.0)  # every keyframe a node: the fixture's are 0.13 s apart


def _stream(feats, truth, budget: int, config: BackendConfig = CONFIG):
    """Keyframes appended one by one with drifting tracked poses, the live graph fed after each;
    returns the keyframes, the graph and the edges each call computed."""
    graph = LiveGraph(PoseGraphBackend(config, RansacConfig(), min_similarity=0.8, seed=0), config)
    keyframes: list[Keyframe] = []
    per_call = []
    for i, (f, t) in enumerate(zip(feats, truth)):
        keyframes.append(Keyframe(f, t @ drift(i), 0.5))
        for _ in range(12):  # mapping cycles between keyframes
            per_call.append(graph.compute_edges(keyframes, budget))
            graph.solve_if_due(keyframes)
    return keyframes, graph, per_call


def _err_m(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a[:3, 3] - b[:3, 3]))


@pytest.mark.parametrize("refine", [True, False])  # False: real time's 3D–3D fits
def test_live_graph_removes_drift_from_emitted_poses(keyframes_and_truth, refine):
    feats, truth = keyframes_and_truth
    # the last keyframe is the "new frame": tracked with the largest drift, emitted from the graph
    config = replace(CONFIG, live_edge_refine=refine)
    keyframes, graph, per_call = _stream(feats[:-1], truth[:-1], budget=2, config=config)
    assert max(per_call) <= 2 and graph.solves > 0
    nodes, poses = graph.graph_poses()
    assert len(nodes) >= len(keyframes) - 1
    tracked_err = np.mean([_err_m(keyframes[k].world_from_cam, truth[k]) for k in nodes])
    graph_err = np.mean([_err_m(p, truth[k]) for k, p in zip(nodes, poses)])
    assert tracked_err > 0.04 and graph_err < 0.2 * tracked_err, (tracked_err, graph_err)
    frame = Keyframe(feats[-1], truth[-1] @ drift(len(feats) - 1), 0.5)
    emitted = graph.emit(keyframes, frame)
    assert _err_m(frame.world_from_cam, truth[-1]) > 0.1
    assert _err_m(emitted, truth[-1]) < 0.02, _err_m(emitted, truth[-1])
    # the map's poses are untouched: only what is emitted is corrected
    assert all(np.allclose(k.world_from_cam, t @ drift(i)) for i, (k, t) in enumerate(zip(keyframes, truth)))


def test_before_a_solve_poses_are_emitted_as_tracked(keyframes_and_truth):
    feats, truth = keyframes_and_truth
    keyframes = [Keyframe(f, t @ drift(i), 0.5) for i, (f, t) in enumerate(zip(feats[:3], truth[:3]))]
    graph = LiveGraph(PoseGraphBackend(CONFIG, RansacConfig(), 0.8, 0), CONFIG)
    graph.compute_edges(keyframes, 100)
    assert not graph.solve_if_due(keyframes)  # no loop edge among three keyframes yet
    assert np.array_equal(graph.emit(keyframes, keyframes[-1]), keyframes[-1].world_from_cam)


def test_nodes_are_spaced_in_time(keyframes_and_truth):
    feats, truth = keyframes_and_truth
    config = BackendConfig(live=True, live_interval_s=0.3)
    graph = LiveGraph(PoseGraphBackend(config, RansacConfig(), 0.8, 0), config)
    keyframes = [Keyframe(f, t.copy(), 0.5) for f, t in zip(feats, truth)]
    while graph.compute_edges(keyframes, 10):
        pass
    stamps = np.array([keyframes[k].features.timestamp for k in graph._nodes])
    assert len(stamps) < len(keyframes) and np.diff(stamps).min() >= 0.3


def test_live_graph_in_offline_presets_only_and_never_on_fixed_poses():
    assert AceSlam(SlamConfig(), 64, device="cpu").live_graph is None  # off unless asked
    for name in PRESETS:  # on offline, off in real time (its edges cost map steps there)
        assert preset_config(name, mode="offline").backend.live
        assert not preset_config(name, mode="realtime").backend.live

    class Fixed:
        moves_poses = False

        def pose(self, feats, tracked):
            return tracked

    live = SlamConfig().with_overrides(backend={"live": True})
    assert AceSlam(live, 64, device="cpu").live_graph is not None
    assert AceSlam(live, 64, device="cpu", poses=Fixed()).live_graph is None


@pytest.mark.parametrize(
    "field, value",
    [
        ("live_interval_s", -0.1),
        ("live_sequential", 0),
        ("live_loop_candidates", -1),
        ("live_edges_per_cycle", 0),
        ("live_solve_every", 0),
        ("live_edge_refine", "false"),  # a string is truthy: refused, not taken as True
        ("live_process", "true"),
    ],
)
def test_invalid_live_config_is_a_config_error(field, value):
    with pytest.raises(ConfigError, match="live"):
        BackendConfig(**{field: value})


def test_the_live_graph_in_its_own_process_removes_drift_and_hands_its_edges_over(keyframes_and_truth):
    """Real time's live graph (``live_process``): edges and solves in a child process, emission here."""
    feats, truth = keyframes_and_truth
    backend = PoseGraphBackend(CONFIG, RansacConfig(), min_similarity=0.8, seed=0)
    graph = LiveGraphProcess(backend, CONFIG, RansacConfig(), min_similarity=0.8, seed=0)
    try:
        keyframes: list[Keyframe] = []
        for i, (f, t) in enumerate(zip(feats[:-1], truth[:-1])):
            keyframes.append(Keyframe(f, t @ drift(i), 0.5))
            assert graph.compute_edges(keyframes, 4) == 1  # sent, not computed here
        # the child works asynchronously: wait for the solution over every node (bounded by a
        # generous limit only, so a loaded machine cannot fail it)
        deadline = time.monotonic() + 300
        while len(graph.graph_poses()[0]) < len(keyframes) - 1 and time.monotonic() < deadline:
            graph.solve_if_due(keyframes)
            time.sleep(0.05)
        nodes, poses = graph.graph_poses()
        assert len(nodes) >= len(keyframes) - 1 and graph.solves > 0
        tracked_err = np.mean([_err_m(keyframes[k].world_from_cam, truth[k]) for k in nodes])
        graph_err = np.mean([_err_m(p, truth[k]) for k, p in zip(nodes, poses)])
        assert tracked_err > 0.04 and graph_err < 0.2 * tracked_err, (tracked_err, graph_err)
        frame = Keyframe(feats[-1], truth[-1] @ drift(len(feats) - 1), 0.5)
        assert _err_m(graph.emit(keyframes, frame), truth[-1]) < 0.02
    finally:
        graph.close()
    # its edges are the backend's now: the graph after the last frame does not compute them again
    assert graph.summary()["edges"] > 0
    assert sum(e is not None for e in backend.export_edges()[0].values()) >= graph.summary()["edges"]
    assert graph.compute_edges(keyframes, 4) == 0  # closed: takes nothing more


def test_live_process_config_runs_the_graph_in_a_child_that_ends_with_the_stream():
    system = AceSlam(SlamConfig().with_overrides(backend={"live": True, "live_process": True}), 64, device="cpu")
    graph = system.live_graph
    assert isinstance(graph, LiveGraphProcess) and not system.has_idle_edges  # nothing for extraction's idle time
    system.end_stream()
    assert graph._process.poll() is not None  # the child exited
    assert AceSlam(SlamConfig().with_overrides(backend={"live": True}), 64, device="cpu").has_idle_edges
