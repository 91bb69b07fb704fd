"""Every tunable of the SDK, with its default, in one place.

All configs are frozen dataclasses passed explicitly. The defaults are the values chosen by
measurement on the benchmark sequences (see README "Chosen hyperparameters" and
``benchmarks/``); the paper leaves most of them unpublished.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any

from aceslam.errors import ConfigError

FEATURE_KINDS = ("xfeat", "xfeat-sparse", "ace")
HEAD_KINDS = ("trimlp", "hommlp")
MODES = ("realtime", "offline")


@dataclass(frozen=True)
class FeatureConfig:
    """Feature extraction. ``scale`` resizes the colour image before the extractor (1.0 = full)."""

    kind: str = "xfeat"
    scale: float = 0.5
    max_keypoints: int = 2048  # xfeat-sparse: top-k keypoints per frame
    # xfeat (dense): also this many XFeat keypoints per frame (sub-pixel, from the same backbone
    # pass) for tracking matches; they never train the map (0 = none). Offline keyframe ATE,
    # 300 frames, 512 → 1024: synthetic 3.6 → 2.6 cm, fr1/rpy 5.2 → 4.0; 2048: no better
    track_keypoints: int = 1024
    ace_weights: str | None = None  # path to user-supplied ACE encoder weights (never bundled)
    num_threads: int = 1  # torch threads of the real-time extraction thread (the other core maps)

    def __post_init__(self) -> None:
        if self.kind not in FEATURE_KINDS:
            raise ConfigError(f"unknown feature extractor {self.kind!r}; choose from {FEATURE_KINDS}")
        if not 0.1 <= self.scale <= 1.0:
            raise ConfigError(f"feature scale must be in [0.1, 1], got {self.scale}")
        if self.num_threads < 1:
            raise ConfigError(f"num_threads must be >= 1, got {self.num_threads}")
        if self.track_keypoints < 0:
            raise ConfigError(f"track_keypoints must be >= 0 (0 = none), got {self.track_keypoints}")


@dataclass(frozen=True)
class HeadConfig:
    """The scene coordinate regression head (the map).

    TriMLP: ``layers`` hidden layers of ``hidden`` units, then logits over three ``grid``×``grid``
    planes whose basis spans ``centre ± basis_half_extent_m`` (centre = centroid of the first
    frame's points). HomMLP: same hidden layers with residual skips, homogeneous output.
    """

    kind: str = "trimlp"
    hidden: int = 128
    layers: int = 3
    grid: int = 16
    basis_half_extent_m: float = 5.0

    def __post_init__(self) -> None:
        if self.kind not in HEAD_KINDS:
            raise ConfigError(f"unknown head {self.kind!r}; choose from {HEAD_KINDS}")
        if self.layers < 1 or self.hidden < 8 or self.grid < 2:
            raise ConfigError(f"head too small: {self}")


@dataclass(frozen=True)
class RansacConfig:
    """Relocalization by RANSAC over 3-point Kabsch hypotheses."""

    hypotheses: int = 64  # H (the current pose joins as one more)
    inlier_threshold_m: float = 0.10  # τ, on the 3D residual distance
    max_points: int = 1024  # features scored per frame (random subset when more)
    refine_iterations: int = 2
    min_inliers: int = 12
    min_inlier_ratio: float = 0.10  # below this the result is success=False
    # with a prior pose: refine it alone first and keep it when its inlier ratio reaches this,
    # skipping the random hypotheses (0 = always run them)
    prior_accept_ratio: float = 0.0
    # with tracking matches: inlier threshold of the refinement after the best hypothesis (0 = τ).
    # Moving content within τ of the right pose otherwise biases every step: synthetic walking
    # person, offline keyframe ATE 24.5 → 6.9 cm (fr1/rpy 4.5 → 5.0, static synthetic 3.7 → 2.5)
    refine_threshold_m: float = 0.05  # (match inliers weighted 5x or 100x the map's: worse)
    # after the Kabsch refinement: Gauss–Newton steps that weigh each residual along its viewing
    # ray less than across it, as the frame's own inliers say depth noise grows with distance
    # (ransac._ray_weights; 0 = off, plain Kabsch)
    ray_iterations: int = 3
    # ... and count the depth term of that noise model this many times (1 = as fitted). A depth
    # sensor's error at range is mostly a fixed pattern over the image, which a 3D-3D fit reads
    # as rotation; the fit only sees its scatter. Bonn (structured light, walls ~3 m): the same
    # point's depth, moved between frames 1 s apart by the ground truth, disagrees by -3 to +6 cm
    # depending on the image column, and 3D-3D relative rotations come out 1.19x the ground
    # truth's (PnP on the same matches: 1.00x; weighting depth 0.01x: 1.02x; see
    # benchmarks/depth_rotation_check.py); our tracked yaw was 1.15x. Offline keyframe ATE, 300
    # frames, SLAM seeds 0 / 1, 1 torch thread, 1 → 30: Bonn 12.6 / 12.5 → 8.1 / 9.0 cm (10: 8.8 /
    # 9.3); fr1/rpy 2.9 / 3.5 → 3.7 / 3.5 (10: 3.6 / 3.8); synthetic with unbiased depth noise (5 mm
    # at 1 m, growing as d²) 2.1 → 2.2 (exact depth: weights ≈ 1, the step mostly skipped). 3
    # seeds, 2 threads: Bonn 12.6 → 8.7, fr1/rpy 3.6 → 4.2. All weights times 0.1 or 0.03
    # instead: Bonn 9.3 / 8.6 and 9.3 / 8.0, fr1/rpy 4.2 / 3.6 and 3.7 / 4.7, noisy synthetic
    # (0.03) 3.0. Real time (back to back, 3 seeds): within its spread
    ray_noise_inflation: float = 30.0

    def __post_init__(self) -> None:
        if (
            self.hypotheses < 1
            or self.inlier_threshold_m <= 0
            or self.max_points < 3
            or self.refine_threshold_m < 0
            or self.refine_iterations < 0
            or self.ray_iterations < 0
            or not self.ray_noise_inflation > 0
        ):
            raise ConfigError(f"invalid RANSAC config: {self}")


# Relocalizing a query against a finished map (no prior pose, no matches): more refinement
# iterations converge further from the best 3-point hypothesis. Recall at 5 cm / 5° on the
# non-keyframes of the map's own sequence, 2 → 5 iterations: demo map 82 → 92% (median 3.0 →
# 2.3 cm), whole fr1/rpy map 49 → 55%; 10 or 20 iterations, IRLS weights, or refining the top 8
# hypotheses: no better. Tracking keeps 2: there the prior is the better start (keyframe ATE of
# the final relocalization with 5: synthetic 1.9 / 2.9 → 2.5 / 3.4 cm).
QUERY_REFINE_ITERATIONS = 5


@dataclass(frozen=True)
class MappingConfig:
    """Keyframes, optimisation window, feature sampling and map optimisation (paper §3.3)."""

    keyframe_interval_s: float = 0.1  # σ
    keyframe_min_inlier_ratio: float = 0.2  # λ_min
    # W_L newest keyframes. 4 rather than 2: more overlap pins each new keyframe, less drift.
    # Measured offline, synthetic 300 frames (scene seed 7), SLAM seeds 0/1/2: 11.1/9.3/7.8 →
    # 4.0/7.1/4.5 cm; scene seed 0: 7.6 → 5.7; moving object: 39 → 25; full fr1/rpy 8.2 → 9.4
    # (one run). Real time, synthetic seeds 0/1: 33 / 36 → 32 / 22 cm.
    window_local: int = 4
    window_global: int = 2  # W_G sampled older keyframes
    alpha: float = 1.0  # window sampling: p ∝ 1/|P| + α(1-λ)
    beta: float = 1.0  # feature sampling: p ∝ uniform + β(1-λ)
    batch_size: int = 256  # B (small batches learn more per sample on CPU: measured)
    steps_per_cycle: int = 16  # N_B
    learning_rate: float = 1e-2
    # tracking prior: the pose predicted at constant velocity from the last two usable frames
    # joins the last pose as a hypothesis (and is tried first) when they are at most this far
    # apart in time (0 = off); the prediction extrapolates at most this many of their intervals.
    # 300 frames, keyframe ATE, off → on: real time fr1/rpy SLAM seeds 0-3 6.0 / 8.4 / 8.5 / 8.3 →
    # 4.7 / 4.0 / 4.8 / 3.7 cm (online 10.1 → 5.9 mean); offline fr1/rpy 3.0 / 4.0 → 2.5 / 3.4,
    # Bonn crowd 30.8 / 28.3 → 22.4 / 20.2; synthetic static and walking person: within noise
    motion_model_max_gap_s: float = 0.5
    motion_model_max_ratio: float = 3.0
    # after this many consecutive frames that fail to relocalize, the next one is taken anyway as
    # a keyframe at the last pose (low λ, so the window favours it): lost tracking recovers
    max_consecutive_failures: int = 3
    bootstrap_steps: int = 40  # map steps on the first frame (real time: frames are skipped meanwhile)
    # True (the paper): the sampled older keyframes of a window are relocalized and their poses
    # moved. False: their poses stay as they were when they left the local window (anchors), only
    # λ is refreshed. Measured offline (keyframe ATE, one run each): full fr1/rpy 15.3 / 9.4 →
    # 8.2 / 9.8 cm (seeds 0 / 1), synthetic 300 frames 12.0 → 11.1 and 8.0 → 7.6 cm, and with 4
    # cycles per frame 7.8 → 5.7 cm: a forgetting map no longer drags old poses with it.
    refine_global_poses: bool = False
    # anchors (refine_global_poses False) only refresh λ, at their fixed pose, on this many features
    # (real-time profile: 3.5 ms to relocalize a window frame, 2.5 ms for λ on 1024 features)
    anchor_ratio_points: int = 256
    offline_cycles_per_frame: int = 2  # offline mode: cycles run after each inserted frame
    # tracking: matches of tracking keypoints (mutual nearest neighbours at least this similar)
    # between a frame and the keyframe before it join the map's correspondences in RANSAC, so a
    # young or coarse map no longer drags poses (1.0 = off). Offline keyframe ATE, 300 frames:
    # synthetic 4.0 → 2.6 cm, fr1/rpy 6.4 → 4.5; real time synthetic 22 → 5.3, fr1/rpy 27 → 8.4
    match_min_similarity: float = 0.7
    # the reference keyframe: 1 = the newest, 3 = the third newest (~0.3 s back). A longer
    # baseline pushes content that moves with the camera past the inlier threshold. Offline
    # keyframe ATE, 300 frames, 1 → 2 → 3: walking person (SLAM seeds 0 / 1) ~7 / 9 → 6.6 / 2.6
    # → 4.3 / 3.5 cm; fr1/rpy 4.8 → 4.1 → 3.9; static synthetic 2.7 → 1.9 (2). Bonn stays ~33
    match_keyframes_back: int = 3
    # moving content: a match to the reference is dropped when the same keypoint, matched to the
    # keyframe twice as far back too, lands farther than this from the same world point (a person
    # who walked in between); 0 = off; skipped when fewer than ``match_consistency_min`` remain.
    # Off by default: not shown to pay. Offline keyframe ATE, 300 frames, 0 → 0.1: Bonn crowd
    # 29.9 / 27.5 → 19.0 / 20.8 cm with 1 torch thread, but 20.0 / 32.2 → 34.0 / 31.3 in the
    # 2-thread benchmark (SLAM seeds 0 / 1: Bonn is chaotic); fr1/rpy 3.9 / 4.2 / 3.9 → 4.3 / 3.7 /
    # 3.6; and it costs 4-6 ms per relocalization (10 → 15.7 ms in real time). Keeping only
    # confirmed matches: Bonn 15.7 / 18.3, fr1/rpy 3.7 / 5.8 / 5.3 (little overlap that far back)
    match_consistency_m: float = 0.0
    match_consistency_min: int = 30
    # moving content (aceslam.slam.moving): a matched tracking keypoint whose world point moved more
    # than this since the reference keyframe is moving (0 = off); dense features with more moving
    # than static matched keypoints within ``moving_radius_m`` (3D) neither score nor train the
    # map. Offline keyframe ATE, 300 frames, SLAM seeds 0 / 1, 1 torch thread, off → 0.15 m: Bonn
    # crowd 33.3 / 22.9 → 11.9 / 12.1 cm (0.10: 12.2, 0.25: 17.6 for seed 0); fr1/rpy 3.0 / 3.4 →
    # 3.8 / 3.9 (false alarms on a static scene); synthetic walking person 1.69 → 1.61, static
    # 1.23 → 1.23. Confirming the motion against the keyframe twice as far back: Bonn 33 / 34.
    moving_threshold_m: float = 0.15
    moving_radius_m: float = 0.2
    # masked dense features that the map already explains at the frame's pose (prediction within
    # τ of the observed world point) are static after all. On fast, blurred rotations keypoints are
    # mismatched and look moved (fr1/rpy: 8-19% of matches, as far apart with ground-truth poses);
    # what the map explains did not move. Offline keyframe ATE, SLAM seed 0, 1 torch thread, off →
    # on: fr1/rpy 300 frames 3.8 → 2.75 cm; whole Bonn crowd 83 → 65. Alone it did not pay in the
    # 3-seed benchmark (2 threads, 300 frames): fr1/rpy 3.6 → 3.8, Bonn 12.1 → 13.1
    # (benchmarks/results/slam_300_3seeds_mapcheck.json); the keyframe rule below needs it (without
    # it the rule refuses static fr1/rpy views: 15 cm, 17 keyframes).
    moving_map_check: bool = True
    # a frame whose static share (dense features not masked as moving) is below this does not
    # become a keyframe (0 = off) unless the last keyframe is older than ``keyframe_max_wait_s``
    # or the camera was moving faster than ``keyframe_wait_max_speed_mps`` when the view filled: a
    # view filled by people at a slow camera teaches the map little but misplaced content (and a
    # map that learns people drags tracking along with them), while a camera that keeps moving
    # needs the map to grow. The speed is measured once, when the share first drops (from poses of
    # clear views: while people fill the view tracking may follow them, and the speed it reports
    # is theirs), and held until the view has been clear for ``crowd_clear_s``.
    # Offline keyframe ATE, 1 torch thread, SLAM seeds 0 / 1 (map check on in all):
    #   whole Bonn crowd (450 frames; people fill half the view from frame ~240, camera ~10 cm/s):
    #     no rule 65 / – (default before, seed 0: 83, 87 in a rerun), always waiting 13.3 / 12.9,
    #     speed-gated 13.3 / 12.9;
    #   synthetic walking person (camera 25-40 cm/s; person up to 52 / 37% of the view), scene seed
    #     2 (SLAM seeds 0 / 1) and 3: default before (no rule, map check off) 1.6 / 1.6 / 1.7,
    #     always waiting 3.4 / 6.4 / 3.4, speed-gated 1.3 / 1.6 / 1.7;
    #   fr1/rpy 300 frames, seed 0: default before 3.8, speed-gated 2.9.
    # Rejected: thresholds 0.6 / 0.8 (no wait; Bonn 20 / 15); a 0.5 s wait (Bonn 12.9, scene seed 2
    # 10.7); gating the wait by the speed measured at each frame (Bonn 61: drifting tracking looks
    # like a fast camera, opens the gate and the map locks the drift in) or by the estimated motion
    # since the last keyframe (10 cm / 15°: Bonn 63); letting low-λ frames bypass the rule (67);
    # taking the refused views as keyframes that train but are no tracking reference (57: the
    # map learning people is the harm). Further masks tried and not kept (same runs, rule off):
    # points in space an earlier keyframe saw through (Bonn 73), no tracking matches while the
    # view is crowded (77).
    keyframe_min_static_share: float = 0.7
    keyframe_max_wait_s: float = 1.0
    keyframe_wait_max_speed_mps: float = 0.2  # 0 = always wait (the ``crowd`` preset)
    crowd_clear_s: float = 1.0
    # after the last frame: map steps over all keyframes at their poses, the learning rate decaying
    # linearly to final_lr_ratio of its value (AceSlam.finalize; 0 = none). Windowed cycles favour
    # new keyframes and the map forgets older ones; 4,000 steps (7-20 s on this CPU) refit them
    # all. Offline, SLAM seed 0 (keyframe ATE; recall at 5 cm / 5° of every non-keyframe): demo
    # scene 300 frames 2.15 cm / 92% → 1.12 cm / 100%; whole fr1/rpy 6.1 cm / 55% → 3.6 cm / 81%.
    # 300 frames, 2 seeds: real time static 6.4 → 1.6 cm, fr1/rpy 7.4 → 6.3; offline fr1 3.9 → 3.2
    final_steps: int = 4000
    final_lr_ratio: float = 0.1
    loss: str = "huber"  # "huber" (robust: measured better) or "l2" (the paper's squared residual)
    huber_delta_m: float = 0.1

    def __post_init__(self) -> None:
        if self.loss not in ("l2", "huber"):
            raise ConfigError(f"unknown loss {self.loss!r}")
        if self.batch_size < 1 or self.steps_per_cycle < 1 or self.learning_rate <= 0:
            raise ConfigError(f"invalid mapping config: {self}")
        if self.match_keyframes_back < 1 or self.anchor_ratio_points < 1:
            raise ConfigError("match_keyframes_back and anchor_ratio_points must be >= 1")
        if self.motion_model_max_gap_s < 0 or self.motion_model_max_ratio <= 0:
            raise ConfigError("motion_model_max_gap_s must be >= 0 (0 = off) and motion_model_max_ratio > 0")
        if self.final_steps < 0 or not 0.0 < self.final_lr_ratio <= 1.0:
            raise ConfigError(f"final_steps must be >= 0 and final_lr_ratio in (0, 1], got {self.final_steps}, {self.final_lr_ratio}")
        if self.moving_threshold_m < 0 or self.moving_radius_m <= 0:
            raise ConfigError("moving_threshold_m must be >= 0 (0 = off) and moving_radius_m > 0")
        if self.keyframe_max_wait_s < 0:
            raise ConfigError(f"keyframe_max_wait_s must be >= 0 (0 = no limit), got {self.keyframe_max_wait_s}")
        if self.keyframe_wait_max_speed_mps < 0 or self.crowd_clear_s < 0:
            raise ConfigError("keyframe_wait_max_speed_mps (0 = always wait) and crowd_clear_s must be >= 0")
        if not 0.0 <= self.keyframe_min_static_share <= 1.0:
            raise ConfigError(f"keyframe_min_static_share is a share in [0, 1] (0 = off), got {self.keyframe_min_static_share}")
        if self.match_consistency_m < 0 or self.match_consistency_min < 0:
            raise ConfigError("match_consistency_m and match_consistency_min must be >= 0 (0 m = off)")
        if not -1.0 <= self.match_min_similarity <= 1.0:
            raise ConfigError(f"match_min_similarity is a cosine in [-1, 1] (1 = off), got {self.match_min_similarity}")


@dataclass(frozen=True)
class SlamConfig:
    """Everything the SLAM system needs. ``device``: "auto" | "cpu" | "cuda"."""

    features: FeatureConfig = field(default_factory=FeatureConfig)
    head: HeadConfig = field(default_factory=HeadConfig)
    ransac: RansacConfig = field(default_factory=RansacConfig)
    mapping: MappingConfig = field(default_factory=MappingConfig)
    mode: str = "realtime"
    # real time on a weak CPU: take at most this many frames per second from the camera (0 = as
    # many as extraction keeps up with), so tracking leaves time for mapping
    realtime_max_fps: float = 10.0
    # real time: the extraction thread, idle between frames, selects and relocalizes the next
    # optimisation window against the map as it is then, so the tracking/mapping thread spends
    # its time on map steps. Off: measured (300 frames, SLAM seeds 0-3) 1.1-1.4x the map steps,
    # but synthetic keyframe ATE 32.6 → 43.2 cm mean (fr1/rpy seeds 2/3: 23.1 / 19.7 → 16.1 /
    # 19.3 cm): the stale window hurts more than the extra steps help
    realtime_async_window: bool = False
    device: str = "auto"
    seed: int = 0
    preset: str = "default"

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f"unknown mode {self.mode!r}; choose from {MODES}")
        if self.device not in ("auto", "cpu", "cuda"):
            raise ConfigError(f"unknown device {self.device!r}; choose auto, cpu or cuda")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def with_overrides(self, **sections: dict[str, Any]) -> "SlamConfig":
        """Copy with fields replaced, e.g. ``with_overrides(head={"kind": "hommlp"}, mode="offline")``."""
        kwargs: dict[str, Any] = {}
        for key, value in sections.items():
            current = getattr(self, key)
            kwargs[key] = replace(current, **value) if isinstance(value, dict) else value
        return replace(self, **kwargs)
