"""The live pose graph in a process of its own (real time: its edges off the SLAM process's GIL).

In real time the SLAM process's threads (camera, extraction, mapping) leave about half a core
idle, but the live graph's edges, computed on those threads, held the GIL for their Python work
and cost mapping its steps (docs/design.md#backend.live). :class:`LiveGraphProcess` keeps the
emission of :class:`~aceslam.slam.drift.LiveGraph` in the SLAM process and moves its edges and
solves to a child process at the lowest CPU priority, meant to work in the idle time only. Off by
default: measured in real time, every keyframe as a node still cost mapping a third to a half of
its steps, and the emission here is what fails (docs/experiments.md#live-graph-process).

* the SLAM process sends each new keyframe's static tracking keypoints (descriptors, camera
  points: ~100 KB) and, with each, the current poses of all keyframes (the mapper moves them);
* the child computes the queued edges one at a time, solves when due and sends the solved node
  poses back; :meth:`LiveGraphProcess.solve_if_due` installs the newest solution;
* :meth:`LiveGraphProcess.close` (after the last frame) stops it and takes its edges into the
  backend's cache, so the graph after the last frame computes only the pairs it has not tried.
"""

from __future__ import annotations

import logging
import os
import socket
import subprocess
import sys
import threading
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any

import numpy as np
import torch

from aceslam.config import BackendConfig, RansacConfig
from aceslam.features.extractors import FrameFeatures
from aceslam.slam.backend import PoseGraphBackend
from aceslam.slam.drift import LiveGraph
from aceslam.slam.frames import Keyframe

log = logging.getLogger(__name__)

#: seconds the child waits for a message when it has no edge to compute
IDLE_POLL_S = 0.02
#: seconds :meth:`LiveGraphProcess.close` waits for the child's edges before giving up on them
CLOSE_TIMEOUT_S = 60.0

#: what the SLAM process sends of a keyframe's static tracking keypoints: descriptors (K, D) and
#: camera points (K, 3), float32, metres
SlimKeyframe = tuple[np.ndarray, np.ndarray]


def slim(kf: Keyframe) -> SlimKeyframe | None:
    """What an edge needs of a keyframe: its static tracking keypoints (None: it has none)."""
    f = kf.features
    if f.track_descriptors_KD is None or f.track_points_K3 is None:
        return None
    keep = slice(None) if kf.moving_K is None else ~kf.moving_K
    descriptors = f.track_descriptors_KD[keep].detach().cpu().numpy()
    points = f.track_points_K3[keep].detach().cpu().numpy()
    return descriptors, points


def _keyframe(s: SlimKeyframe | None, index: int, timestamp: float) -> Keyframe:
    """A keyframe in the child: only the tracking keypoints (no dense features)."""
    empty = torch.zeros((0, 3))
    descriptors, points = (None, None) if s is None else (torch.from_numpy(s[0]), torch.from_numpy(s[1]))
    features = FrameFeatures(index, timestamp, empty, empty, np.zeros((0, 2)), np.zeros((0, 3), np.uint8), descriptors, points)
    return Keyframe(features, np.eye(4), 0.0)


def _idle_priority() -> None:
    """Run on idle CPU only (Linux SCHED_IDLE; else the lowest nice): camera, extraction and mapping
    come first. SCHED_IDLE kept more map steps than nice 19 (docs/experiments.md#live-graph-process)."""
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (AttributeError, OSError):
        if hasattr(os, "nice"):
            os.nice(19)


def _serve(conn: Connection) -> None:
    """The child's loop: take its config, then keyframes and poses; compute edges, solve, answer
    solutions; on ``stop`` answer the edge cache and return."""
    _, config, ransac, min_similarity, seed = conn.recv()
    torch.set_num_threads(1)
    _idle_priority()
    backend = PoseGraphBackend(config, ransac, min_similarity, seed)
    graph = LiveGraph(backend, config)
    keyframes: list[Keyframe] = []
    busy = False
    while True:
        while conn.poll(0 if busy else IDLE_POLL_S):
            msg = conn.recv()
            if msg[0] == "stop":
                conn.send(("edges", backend.export_edges(), graph.summary()))
                return
            _, new, poses = msg  # ("keyframes", [(index, timestamp, slim or None)], (K, 4, 4))
            for index, timestamp, s in new:
                assert index == len(keyframes)  # keyframes are only appended
                keyframes.append(_keyframe(s, index, timestamp))
            for kf, pose in zip(keyframes, poses):
                kf.world_from_cam = pose
        busy = graph.compute_edges(keyframes, 1) > 0
        if graph.solve_if_due(keyframes):
            nodes, solved = graph.graph_poses()
            conn.send(("solved", nodes, np.stack(solved), graph.summary()))


class LiveGraphProcess(LiveGraph):
    """:class:`LiveGraph` whose edges and solves run in a child process; emission stays here.

    :meth:`compute_edges` sends the keyframes the child has not seen (it computes nothing here);
    :meth:`solve_if_due` installs the child's newest solution."""

    computes_here = False

    def __init__(
        self, backend: PoseGraphBackend, config: BackendConfig, ransac: RansacConfig, min_similarity: float, seed: int
    ) -> None:
        super().__init__(backend, config)
        # a fresh interpreter (not multiprocessing's spawn, which re-runs the user's main module
        # when it has no ``__main__`` guard; not fork, which can deadlock with torch's threads)
        here, there = socket.socketpair()
        self._process = subprocess.Popen(
            [sys.executable, "-m", __name__, str(there.fileno())], pass_fds=(there.fileno(),), close_fds=True
        )
        there.close()
        self._conn = Connection(here.detach())
        self._send(("config", config, ransac, min_similarity, seed))
        self._sent = 0  # keyframes sent
        self._summary: dict[str, int] = super().summary()
        self._closed = False
        self._send_lock = threading.Lock()  # the SLAM loop and real-time extraction may both call

    def compute_edges(self, keyframes: list[Keyframe], budget: int, poll: Callable[[], None] | None = None) -> int:
        """Send the keyframes appended since the last call, with every keyframe's pose; returns how many."""
        with self._send_lock:
            count = len(keyframes)
            if self._closed or self._sent == count:
                return 0
            new = [(k, float(keyframes[k].features.timestamp), slim(keyframes[k])) for k in range(self._sent, count)]
            poses = np.stack([kf.world_from_cam for kf in keyframes[:count]])
            if not self._send(("keyframes", new, poses)):
                return 0
            self._sent = count
            return len(new)

    def solve_if_due(self, keyframes: list[Keyframe]) -> bool:
        """Install the newest solution the child sent since the last call; True when there was one."""
        latest = None
        while not self._closed and self._poll():
            msg = self._conn.recv()
            if msg[0] == "solved":
                latest = msg
        if latest is None:
            return False
        _, nodes, solved, self._summary = latest
        self._nodes, self._solved = list(nodes), list(solved)
        self.solves = self._summary["solves"]
        return True

    def summary(self) -> dict[str, int]:
        return dict(self._summary)

    def close(self) -> None:
        """Stop the child and take its edges into the backend's cache (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._send(("stop",)) and self._conn.poll(CLOSE_TIMEOUT_S):
                while True:
                    msg = self._conn.recv()
                    if msg[0] == "edges":
                        self.backend.import_edges(msg[1])
                        self._summary = msg[2]
                        break
        except (EOFError, OSError) as e:  # the child died: the final graph computes its edges itself
            log.warning("live graph process lost: %s", e)
        finally:
            self._conn.close()
            try:
                self._process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self._process.kill()
                self._process.wait()

    def _send(self, msg: tuple[Any, ...]) -> bool:
        try:
            self._conn.send(msg)
            return True
        except (BrokenPipeError, OSError) as e:
            log.warning("live graph process lost: %s", e)
            self._closed = True
            return False

    def _poll(self) -> bool:
        try:
            return self._conn.poll(0)
        except (EOFError, OSError):
            self._closed = True
            return False


if __name__ == "__main__":  # the child: python -m aceslam.slam.drift_worker FD
    try:
        _serve(Connection(int(sys.argv[1])))
    except (EOFError, BrokenPipeError, KeyboardInterrupt):  # the SLAM process went away
        pass
