"""Live drift correction of the online poses: a keyframe pose graph while the stream runs.

Online poses drift: each frame is tracked against a young map and recent keyframes, whose errors
it carries on. The pose graph of :mod:`aceslam.slam.backend` removes drift from the keyframes,
but only after the last frame. :class:`LiveGraph` builds a graph of the same edges while frames
come in, over keyframes at least ``live_interval_s`` apart (its nodes), a bounded number of edges
per call so the cost per cycle stays constant, and solves it when loop edges came in. Its
solution is kept beside the keyframes: the map and tracking keep their poses (a map trained on
poses that jump would be pulled two ways). Each emitted online pose is the frame's keypoint pose
relative to the newest solved node, placed at that node's graph pose: keypoint matches are twice
as precise as tracking's relative poses, which lean on the map (docs/design.md#backend.live).
The graph after the last frame reuses its edges (refining on pixels those it took as 3D–3D fits).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

import numpy as np

from aceslam.config import BackendConfig
from aceslam.slam.backend import Edge, PoseGraphBackend
from aceslam.slam.frames import Keyframe

log = logging.getLogger(__name__)

#: noise of tracking's relative pose between consecutive nodes, in units of a keypoint edge's: these
#: keep the graph connected where people hide the keypoints (Bonn: nodes 0.3 s apart broke without
#: them), while measured keypoint edges, twice as precise (docs/experiments.md#graph-edges), lead
TRACKED_EDGE_SCALE = 5.0
#: a solve costs about the number of nodes: solving at most every nodes / this many new nodes keeps
#: the solves' cost per node constant however long the run (the emitted poses lag that many nodes)
SOLVE_SPACING = 50


class LiveGraph:
    """The live graph over the keyframes of one run (they are only appended: an index names one).

    :meth:`compute_edges` may run on any thread (the SLAM loop's cycles, real-time extraction
    when idle); :meth:`solve_if_due` and :meth:`emit` on the thread that owns the poses."""

    #: its edges are computed by :meth:`compute_edges` on the caller's thread (not in another process)
    computes_here = True

    def __init__(self, backend: PoseGraphBackend, config: BackendConfig) -> None:
        self.backend, self.config = backend, config
        self._lock = threading.Lock()  # the nodes, queue and edges (one thread computes edges at a time)
        self._nodes: list[int] = [0]  # keyframe index of each graph node
        self._considered = 1  # keyframes before this index were considered as nodes
        self._queue: list[tuple[int, int, bool]] = []  # node pairs (positions) queued, not yet computed
        self._edges: list[Edge] = []  # between node positions
        self._loops = 0  # loop edges found
        self._loops_solved = 0  # ... of them in the graph at the last solve
        self._solved: list[np.ndarray] = []  # graph poses (4×4) of nodes 0..len-1 at the last solve
        self.solves = 0

    def compute_edges(self, keyframes: list[Keyframe], budget: int, poll: Callable[[], None] | None = None) -> int:
        """Compute at most ``budget`` queued edges (``poll`` after each); returns how many. A caller
        that finds another thread at work returns at once."""
        done = 0
        while done < budget and self._lock.acquire(blocking=False):
            try:
                if not self._queue and not self._queue_next_node(keyframes):
                    break
                i, j, is_loop = self._queue.pop(0)
                e = self.backend.cached_edge(keyframes, self._nodes[i], self._nodes[j], self.config.live_edge_refine)
                if e is not None:
                    self._edges.append(Edge(i, j, e.i_from_j, e.inliers))
                    self._loops += is_loop
            finally:
                self._lock.release()
            done += 1
            if poll is not None:
                poll()
        return done

    def _queue_next_node(self, keyframes: list[Keyframe]) -> bool:
        """Make the next keyframe far enough in time from the newest node a node and queue its pairs."""
        while self._considered < len(keyframes):
            k = self._considered
            self._considered += 1
            last = keyframes[self._nodes[-1]].features.timestamp
            if keyframes[k].features.timestamp - last < self.config.live_interval_s:
                continue
            self._nodes.append(k)
            poses = np.stack(self._graph_poses(keyframes, len(self._nodes)))
            cfg = self.config
            self._queue = self.backend.pairs_of(poses, len(self._nodes) - 1, cfg.live_sequential, cfg.live_loop_candidates)
            return bool(self._queue)
        return False

    def solve_if_due(self, keyframes: list[Keyframe]) -> bool:
        """Solve the graph over the nodes whose pairs are all computed, when loop edges came in since
        the last solve and ``live_solve_every`` nodes (or a fiftieth of them) joined. True when it solved."""
        with self._lock:
            complete = len(self._nodes) - (1 if self._queue else 0)  # nodes [0, complete) have all their edges
            loops = self._loops
            every = max(self.config.live_solve_every, complete // SOLVE_SPACING)
            if loops == self._loops_solved or complete - len(self._solved) < every:
                return False
            edges = [e for e in self._edges if e.j < complete]
            initial = self._graph_poses(keyframes, complete)
            tracked = [keyframes[k].world_from_cam for k in self._nodes[:complete]]
        odometry = [Edge(n - 1, n, np.linalg.inv(tracked[n - 1]) @ tracked[n], 0) for n in range(1, complete)]
        solved, before, after = self.backend.solve(initial, edges, odometry, TRACKED_EDGE_SCALE)
        self._solved, self._loops_solved = solved, loops
        self.solves += 1
        log.debug("live graph: %d nodes, %d edges, error %.1f -> %.1f", complete, len(edges), before, after)
        return True

    def emit(self, keyframes: list[Keyframe], frame: Keyframe) -> np.ndarray:
        """The online pose to emit for a just-tracked ``frame`` (4×4, the graph's world): its
        keypoint pose relative to the newest solved node at that node's graph pose; else (too few
        matches) its tracked pose corrected as that node's is; as tracked before the first solve."""
        if not self._solved:
            return frame.world_from_cam.copy()
        n = len(self._solved) - 1
        node = keyframes[self._nodes[n]]
        if node is not frame:
            rel = self.backend.relative(node, frame, self.config.live_edge_refine)
            if rel is not None:
                return self._solved[n] @ rel[0]
        return self._correction(keyframes) @ frame.world_from_cam

    def close(self) -> None:
        """The stream ended: no more keyframes (nothing to release here)."""

    def summary(self) -> dict[str, int]:
        """Counts for a run's outputs: nodes, edges (loop edges among them), nodes solved, solves."""
        return {
            "nodes": len(self._nodes),
            "edges": len(self._edges),
            "loop_edges": self._loops,
            "solved": len(self._solved),
            "solves": self.solves,
        }

    def graph_poses(self) -> tuple[list[int], list[np.ndarray]]:
        """The solved nodes: their keyframe indices and graph poses (4×4)."""
        solved = list(self._solved)
        return self._nodes[: len(solved)], solved

    def _correction(self, keyframes: list[Keyframe]) -> np.ndarray:
        n = len(self._solved) - 1
        return self._solved[n] @ np.linalg.inv(keyframes[self._nodes[n]].world_from_cam)

    def _graph_poses(self, keyframes: list[Keyframe], count: int) -> list[np.ndarray]:
        """Graph poses of the first ``count`` nodes: solved ones as solved, newer ones as tracked and corrected."""
        solved = self._solved[:count]
        c = self._correction(keyframes) if self._solved else np.eye(4)
        return list(solved) + [c @ keyframes[k].world_from_cam for k in self._nodes[len(solved) : count]]
