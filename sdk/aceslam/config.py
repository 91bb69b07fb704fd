"""Every tunable of the SDK, with its default, in one place.

All configs are frozen dataclasses passed explicitly and validated on construction
(:class:`~aceslam.errors.ConfigError`). One comment per field: meaning, unit, what 0 / off means.
Why each default is what it is (the measurement that decided it) is in ``docs/design.md``, under
the heading named after the field; the paper leaves most of them unpublished.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any, Literal, get_args

from aceslam.errors import ConfigError

FeatureKind = Literal["xfeat", "xfeat-sparse", "ace"]
HeadKind = Literal["trimlp", "hommlp"]
Mode = Literal["realtime", "offline"]
Device = Literal["auto", "cpu", "cuda"]
Loss = Literal["huber", "l2"]
FeatureRuntime = Literal["onnx", "torch"]

FEATURE_KINDS: tuple[str, ...] = get_args(FeatureKind)
FEATURE_RUNTIMES: tuple[str, ...] = get_args(FeatureRuntime)
HEAD_KINDS: tuple[str, ...] = get_args(HeadKind)
MODES: tuple[str, ...] = get_args(Mode)
DEVICES: tuple[str, ...] = get_args(Device)

# Refinement iterations when relocalizing a query against a finished map (tracking keeps
# RansacConfig.refine_iterations): docs/design.md#query_refine_iterations
QUERY_REFINE_ITERATIONS = 5
# Ray-weighted refinement steps against a finished map (the keyframes' final relocalization,
# queries); tracking keeps RansacConfig.ray_iterations: docs/design.md#query_ray_iterations
QUERY_RAY_ITERATIONS = 0
# A query's pose is returned only at this inlier ratio λ or more ("not found" below; SLAM keeps
# RansacConfig.min_inlier_ratio): a wrong pose is worse than none: docs/design.md#query_min_inlier_ratio
QUERY_MIN_INLIER_RATIO = 0.20


def _choice(value: str, choices: tuple[str, ...], what: str) -> None:
    if value not in choices:
        raise ConfigError(f"unknown {what} {value!r}; choose from {choices}")


@dataclass(frozen=True)
class FeatureConfig:
    """Feature extraction (docs/design.md#features)."""

    kind: FeatureKind = "xfeat"  # extractor: XFeat dense, XFeat sparse keypoints, ACE encoder
    scale: float = 0.5  # colour image resize factor before the extractor, in [0.1, 1] (1 = full)
    max_keypoints: int = 2048  # xfeat-sparse: top-k keypoints per frame
    track_keypoints: int = 1024  # xfeat: sub-pixel keypoints per frame for tracking matches only (0 = none)
    ace_weights: str | None = None  # path to user-supplied ACE encoder weights (never bundled)
    num_threads: int = 1  # torch threads of the real-time extraction thread (the other core maps)
    runtime: FeatureRuntime = "onnx"  # XFeat's network on the CPU: onnxruntime (faster) or torch; CUDA: torch

    def __post_init__(self) -> None:
        _choice(self.kind, FEATURE_KINDS, "feature extractor")
        _choice(self.runtime, FEATURE_RUNTIMES, "feature runtime")
        if not 0.1 <= self.scale <= 1.0:
            raise ConfigError(f"feature scale must be in [0.1, 1], got {self.scale}")
        if self.num_threads < 1:
            raise ConfigError(f"num_threads must be >= 1, got {self.num_threads}")
        if self.track_keypoints < 0:
            raise ConfigError(f"track_keypoints must be >= 0 (0 = none), got {self.track_keypoints}")


@dataclass(frozen=True)
class HeadConfig:
    """The scene coordinate regression head, i.e. the map (docs/design.md#head).

    TriMLP: ``layers`` hidden layers of ``hidden`` units, then logits over three ``grid``×``grid``
    planes whose basis spans ``centre ± basis_half_extent_m`` (centre = centroid of the first
    frame's points). HomMLP: same hidden layers with residual skips, homogeneous output.
    """

    kind: HeadKind = "trimlp"  # TriMLP (triplane voting, paper §3.2) or HomMLP (ACE-style)
    hidden: int = 128  # units per hidden layer
    layers: int = 3  # hidden layers
    grid: int = 16  # TriMLP: basis points per plane side
    basis_half_extent_m: float = 5.0  # TriMLP: half the side of the basis cube, metres

    def __post_init__(self) -> None:
        _choice(self.kind, HEAD_KINDS, "head")
        if self.layers < 1 or self.hidden < 8 or self.grid < 2:
            raise ConfigError(f"head too small: {self}")


@dataclass(frozen=True)
class RansacConfig:
    """Relocalization by RANSAC over 3-point Kabsch hypotheses (docs/design.md#ransac)."""

    hypotheses: int = 64  # H, random 3-point hypotheses (a prior pose joins as one more)
    inlier_threshold_m: float = 0.10  # τ, on the 3D residual distance, metres
    max_points: int = 1024  # features scored per frame (a random subset when more)
    refine_iterations: int = 2  # Kabsch refits on the best hypothesis's inliers
    min_inliers: int = 12  # fewer inliers: success=False
    min_inlier_ratio: float = 0.10  # lower λ: success=False
    prior_accept_ratio: float = 0.0  # a prior refined alone is kept when its λ reaches this (0 = always run the hypotheses)
    refine_threshold_m: float = 0.05  # inlier threshold of the refinement with tracking matches, metres (0 = τ)
    map_refine_threshold_m: float = 0.0  # inlier threshold of the refinement on the map's points alone, metres (0 = τ)
    ray_iterations: int = 3  # Gauss–Newton steps weighing residuals along the viewing ray (0 = plain Kabsch)
    ray_noise_inflation: float = 30.0  # times the fitted depth-noise term counts in those steps (1 = as fitted)

    def __post_init__(self) -> None:
        if (
            self.hypotheses < 1
            or self.inlier_threshold_m <= 0
            or self.max_points < 3
            or self.refine_threshold_m < 0
            or self.map_refine_threshold_m < 0
            or self.refine_iterations < 0
            or self.ray_iterations < 0
            or not self.ray_noise_inflation > 0
        ):
            raise ConfigError(f"invalid RANSAC config: {self}")


@dataclass(frozen=True)
class TrackingConfig:
    """Tracking aids beside the map: keypoint matches, the motion model, loss recovery (docs/design.md#tracking)."""

    match_min_similarity: float = 0.7  # cosine for a mutual keypoint match to a reference keyframe (1 = no matches)
    match_keyframes_back: int = 3  # the reference keyframe: 1 = the newest, 3 = the third newest
    match_consistency_m: float = (
        0.0  # drop a match whose world point disagrees with the keyframe twice as far back by more, metres (0 = off)
    )
    match_consistency_min: int = 30  # ... unless fewer matches than this would remain
    motion_model_max_gap_s: float = (
        0.5  # constant-velocity prior from the last two usable frames at most this far apart, s (0 = off)
    )
    motion_model_max_ratio: float = 3.0  # the prior extrapolates at most this many of their intervals
    max_consecutive_failures: int = 3  # after this many failed frames the next is used at the last pose (lost tracking recovers)

    def __post_init__(self) -> None:
        if not -1.0 <= self.match_min_similarity <= 1.0:
            raise ConfigError(f"match_min_similarity is a cosine in [-1, 1] (1 = off), got {self.match_min_similarity}")
        if self.match_keyframes_back < 1:
            raise ConfigError("match_keyframes_back must be >= 1")
        if self.match_consistency_m < 0 or self.match_consistency_min < 0:
            raise ConfigError("match_consistency_m and match_consistency_min must be >= 0 (0 m = off)")
        if self.motion_model_max_gap_s < 0 or self.motion_model_max_ratio <= 0:
            raise ConfigError("motion_model_max_gap_s must be >= 0 (0 = off) and motion_model_max_ratio > 0")
        if self.max_consecutive_failures < 0:
            raise ConfigError("max_consecutive_failures must be >= 0")


@dataclass(frozen=True)
class KeyframeConfig:
    """When a tracked frame becomes a keyframe (docs/design.md#keyframes)."""

    interval_s: float = 0.1  # σ: a keyframe when more than this passed since the last one, s
    min_inlier_ratio: float = 0.2  # λ_min: ... or when λ is below this
    min_static_share: float = 0.7  # a view with less static content waits (0 = never waits)
    max_wait_s: float = 1.0  # ... at most this long since the last keyframe, s (0 = no limit)
    wait_max_speed_mps: float = (
        0.2  # ... and only when the camera moved slower than this as the view filled, m/s (0 = always wait)
    )
    crowd_clear_s: float = 1.0  # the measured speed holds until the view has been clear this long, s

    def __post_init__(self) -> None:
        if not 0.0 <= self.min_static_share <= 1.0:
            raise ConfigError(f"min_static_share is a share in [0, 1] (0 = off), got {self.min_static_share}")
        if self.max_wait_s < 0:
            raise ConfigError(f"max_wait_s must be >= 0 (0 = no limit), got {self.max_wait_s}")
        if self.wait_max_speed_mps < 0 or self.crowd_clear_s < 0:
            raise ConfigError("wait_max_speed_mps (0 = always wait) and crowd_clear_s must be >= 0")


@dataclass(frozen=True)
class MovingConfig:
    """Moving content kept out of scoring and training (docs/design.md#moving-content)."""

    threshold_m: float = 0.15  # a matched keypoint whose world point moved more since its reference is moving, metres (0 = off)
    radius_m: float = (
        0.2  # dense features with more moving than static keypoints within this (3D, camera frame) are masked, metres
    )
    map_check: bool = True  # masked features the map already explains at the frame's pose are static again
    max_rotation_deg: float = 30.0  # no mask for a frame turned more than this from its reference, degrees (0 = no limit)

    def __post_init__(self) -> None:
        if self.threshold_m < 0 or self.radius_m <= 0 or self.max_rotation_deg < 0:
            raise ConfigError("moving threshold_m (0 = off), max_rotation_deg (0 = no limit) must be >= 0 and radius_m > 0")


@dataclass(frozen=True)
class MappingConfig:
    """Optimisation window, feature sampling and map steps (paper §3.3; docs/design.md#mapping)."""

    window_local: int = 4  # W_L newest keyframes in every window
    window_global: int = 2  # W_G older keyframes sampled per window
    alpha: float = 1.0  # window sampling: p ∝ 1/|P| + α(1-λ)
    beta: float = 1.0  # feature sampling: p ∝ uniform + β(1-λ)
    batch_size: int = 256  # B, features per map step
    steps_per_cycle: int = 16  # N_B, map steps per cycle
    learning_rate: float = 1e-2  # AdamW
    bootstrap_steps: int = 40  # map steps on the first frame before tracking starts
    refine_global_poses: bool = False  # move the sampled older keyframes' poses too (the paper); False: λ only (anchors)
    anchor_ratio_points: int = 256  # features scored for an anchor's λ at its fixed pose
    offline_cycles_per_frame: int = 2  # offline mode: cycles after each inserted frame
    loss: Loss = "huber"  # "huber" (robust) or "l2" (the paper's squared residual)
    huber_delta_m: float = 0.1  # Huber's quadratic-to-linear point, metres

    def __post_init__(self) -> None:
        _choice(self.loss, get_args(Loss), "loss")
        if self.batch_size < 1 or self.steps_per_cycle < 1 or self.learning_rate <= 0:
            raise ConfigError(f"invalid mapping config: {self}")
        if self.anchor_ratio_points < 1:
            raise ConfigError("anchor_ratio_points must be >= 1")


@dataclass(frozen=True)
class FinalizeConfig:
    """The refit over all keyframes after the last frame (docs/design.md#finalize)."""

    steps: int = 4000  # the fewest map steps over all keyframes at their poses (0 = no finalize)
    steps_per_keyframe: int = 0  # more for more keyframes: this many each, from ``steps`` up (0 = ``steps`` exactly)
    max_steps: int = 20000  # ``steps_per_keyframe`` adds steps up to this many (bounds the refit's time)
    lr_ratio: float = 0.1  # the learning rate decays linearly to this share of its value
    batch_size: int = 0  # features per finalize step (0 = mapping.batch_size)
    refine_threshold_m: float = 0.05  # the keyframes relocalized against the final map refine on points this close, m (0 = τ)
    head_hidden: int = 0  # > 0: the refit trains a new head this wide from scratch (0 = the streamed head, refitted)

    def __post_init__(self) -> None:
        if self.steps < 0 or not 0.0 < self.lr_ratio <= 1.0:
            raise ConfigError(f"finalize steps must be >= 0 and lr_ratio in (0, 1], got {self.steps}, {self.lr_ratio}")
        if self.steps_per_keyframe < 0 or self.max_steps < 0:
            raise ConfigError(
                f"finalize.steps_per_keyframe and max_steps must be >= 0, got {self.steps_per_keyframe}, {self.max_steps}"
            )
        if self.batch_size < 0:
            raise ConfigError(f"finalize.batch_size must be >= 0, got {self.batch_size}")
        if self.refine_threshold_m < 0:
            raise ConfigError(f"finalize.refine_threshold_m must be >= 0, got {self.refine_threshold_m}")
        if self.head_hidden < 0:
            raise ConfigError(f"finalize.head_hidden must be >= 0, got {self.head_hidden}")

    def total_steps(self, num_keyframes: int) -> int:
        """Map steps of the refit over ``num_keyframes`` keyframes (0 when finalizing is off)."""
        if self.steps == 0 or num_keyframes == 0:
            return 0
        return max(self.steps, min(self.max_steps, self.steps_per_keyframe * num_keyframes))


@dataclass(frozen=True)
class BackendConfig:
    """The keyframe pose graph solved after the last frame, before the final refit, and one while
    the stream runs that corrects the emitted online poses (docs/design.md#backend)."""

    enabled: bool = True  # correct the keyframe poses with a pose graph before finalizing (False = as tracked)
    sequential: int = 5  # edges from each keyframe to this many previous keyframes
    loop_candidates: int = 16  # older keyframes near a keyframe's pose tried as loop edges, spread over time (0 = none)
    loop_max_distance_m: float = 1.6  # loop candidates: camera centres closer than this, metres
    loop_max_angle_deg: float = 45.0  # loop candidates: viewing directions closer than this, degrees
    min_inliers: int = 40  # an edge needs this many 3D–3D tracking-keypoint inliers
    min_inlier_ratio: float = 0.3  # and this share of its matches
    inlier_threshold_m: float = 0.03  # RANSAC residual of an edge's matches, metres
    edge_refine_iterations: int = 10  # Gauss–Newton steps on an edge's inliers' reprojection error, both ways (0 = the 3D–3D fit)
    edge_depth_baseline_m: float = 0.3  # that refinement's inverse-depth term, as a stereo baseline, metres (0 = none)
    edge_exact_depth_per_m: float = 0.001  # views whose inverse depths agree this well (robust sigma, 1/m) keep the 3D–3D fit
    depth_calibration_rounds: int = 2  # fit the depth's fixed pattern on the edges' matches, correct, re-solve (0 = off)
    depth_calibration_threshold_m: float = 0.05  # that fit's matches: within this in 3D at the solved poses, m
    depth_calibration_min_points: int = 2000  # and needs this many match directions (else depth as measured)
    sigma_trans_m: float = 0.01  # an edge's translation noise (before the robust kernel), metres
    sigma_rot_deg: float = 0.5  # an edge's rotation noise, degrees
    live: bool = False  # correct the online poses by a graph solved while the stream runs (on in offline presets)
    live_interval_s: float = 0.0  # live graph: its nodes are keyframes at least this far apart in time, s (0 = every keyframe)
    live_sequential: int = 3  # live graph: edges from each node to this many previous nodes
    live_loop_candidates: int = 6  # live graph: older nodes near a node's pose tried as loop edges
    live_edges_per_cycle: int = 4  # live graph: edges computed per mapping cycle at most (a constant cost per cycle)
    live_solve_every: int = 1  # live graph: solved when this many nodes joined since the last solve (and a loop edge)
    live_edge_refine: bool = True  # live graph: edges, emitted poses refined on pixels (False: 3D–3D fits; final graph refines)
    live_process: bool = False  # live graph: edges and solves in a child process at idle priority (off the GIL)

    def __post_init__(self) -> None:
        live_counts = (self.live_sequential, self.live_edges_per_cycle, self.live_solve_every)
        if min(live_counts) < 1 or self.live_loop_candidates < 0 or self.live_interval_s < 0:
            raise ConfigError(f"invalid live backend config: {self}")
        for name in ("live_edge_refine", "live_process"):
            if not isinstance(getattr(self, name), bool):  # e.g. "false" from a config file: truthy
                raise ConfigError(f"{name} must be true or false, got {getattr(self, name)!r}")
        if self.sequential < 1 or self.loop_candidates < 0 or self.min_inliers < 3 or not 0 <= self.min_inlier_ratio <= 1:
            raise ConfigError(f"invalid backend config: {self}")
        if min(self.loop_max_distance_m, self.loop_max_angle_deg, self.inlier_threshold_m) <= 0:
            raise ConfigError(f"backend distances and thresholds must be > 0: {self}")
        if self.sigma_trans_m <= 0 or self.sigma_rot_deg <= 0:
            raise ConfigError(f"backend noise must be > 0: {self}")
        if (
            self.depth_calibration_rounds < 0
            or self.depth_calibration_min_points < 100
            or self.depth_calibration_threshold_m <= 0
        ):
            raise ConfigError(
                "depth_calibration_rounds must be >= 0, depth_calibration_min_points >= 100 and depth_calibration_threshold_m > 0, got "
                f"{self.depth_calibration_rounds}, {self.depth_calibration_min_points}, {self.depth_calibration_threshold_m}"
            )
        if min(self.edge_refine_iterations, self.edge_depth_baseline_m, self.edge_exact_depth_per_m) < 0:
            raise ConfigError(
                "edge_refine_iterations, edge_depth_baseline_m and edge_exact_depth_per_m must be >= 0, got "
                f"{self.edge_refine_iterations}, {self.edge_depth_baseline_m}, {self.edge_exact_depth_per_m}"
            )


@dataclass(frozen=True)
class FlowConfig:
    """Real time: a pose for every camera frame by flow from the newest SLAM-tracked frame (docs/design.md#flow)."""

    enabled: bool = True  # real time: pose every camera frame by flow (False: only the frames SLAM takes get one)
    scale: float = 0.5  # flow on the grey image resized by this (0.5: 320×240 of 640×480)
    max_points: int = 300  # world points followed (the newest SLAM frame's keypoints first)
    window_px: int = 11  # Lucas-Kanade window at ``scale``, pixels
    levels: int = 3  # pyramid levels above the flow image (fr1/rpy's fast turns: 2 levels posed 77%, 3 81%)
    max_forward_backward_px: float = 0.5  # a keypoint must flow back within this, pixels at ``scale``
    ransac_iterations: int = 32  # RANSAC hypotheses of the pose (2-ray samples: most are right)
    reprojection_px: float = 4.0  # inlier threshold, pixels at ``scale`` (SLAM's centres jitter by cm)
    min_inliers: int = 30  # a pose needs this many inliers
    min_inlier_ratio: float = 0.5  # and this share of the keypoints followed
    velocity_window_s: float = 0.35  # centre and velocity fitted to SLAM's centres of this last span, seconds (one centre: held)
    max_speed_mps: float = 1.5  # a faster fitted velocity is a tracking jump: centre held
    measure_centre: bool = True  # centre by PnP on the followed points (False: the constant-velocity prediction)
    pnp_reprojection_px: float = 2.0  # PnP-RANSAC inlier threshold, pixels at ``scale``
    max_centre_shift_m: float = 0.5  # a PnP centre further from the prediction is a failed fit: prediction kept
    smoothing_s: float = 1.0  # a new reference's jump of the centre is spread over this time constant, s (0 = taken at once)
    worker_nice: int = 10  # extraction and SLAM threads run this much nicer than the camera thread (Linux)

    def __post_init__(self) -> None:
        if self.max_points < 4 or self.min_inliers < 4 or self.window_px < 3 or self.levels < 0 or self.ransac_iterations < 1:
            raise ConfigError(f"invalid flow config: {self}")
        if (
            not 0 <= self.worker_nice <= 19
            or not 0 < self.scale <= 1
            or self.reprojection_px <= 0
            or self.pnp_reprojection_px <= 0
            or self.max_centre_shift_m <= 0
            or self.smoothing_s < 0
            or self.velocity_window_s < 0
            or not 0 <= self.min_inlier_ratio <= 1
        ):
            raise ConfigError(f"invalid flow config: {self}")
        if not isinstance(self.measure_centre, bool):  # e.g. "false" from a config file: truthy
            raise ConfigError(f"flow.measure_centre must be a bool, got {self.measure_centre!r}")


@dataclass(frozen=True)
class SlamConfig:
    """Everything the SLAM system needs."""

    features: FeatureConfig = field(default_factory=FeatureConfig)
    head: HeadConfig = field(default_factory=HeadConfig)
    ransac: RansacConfig = field(default_factory=RansacConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    keyframes: KeyframeConfig = field(default_factory=KeyframeConfig)
    moving: MovingConfig = field(default_factory=MovingConfig)
    mapping: MappingConfig = field(default_factory=MappingConfig)
    finalize: FinalizeConfig = field(default_factory=FinalizeConfig)
    backend: BackendConfig = field(default_factory=BackendConfig)
    flow: FlowConfig = field(default_factory=FlowConfig)
    mode: Mode = "realtime"  # strict real time (frames skipped while busy) or offline (every frame)
    realtime_max_fps: float = 10.0  # real time: frames taken per second at most (0 = as many as extraction keeps up with)
    realtime_async_window: bool = (
        False  # real time: the idle extraction thread prepares the next window (docs/design.md#real-time)
    )
    device: Device = "auto"  # "auto" = CUDA when present
    cpu_threads: int | None = None  # torch threads offline and when finishing (None = the CPUs free when each starts)
    seed: int = 0  # head initialisation and every random draw of the run
    preset: str = "default"  # the preset this config came from (recorded in outputs)

    def __post_init__(self) -> None:
        _choice(self.mode, MODES, "mode")
        _choice(self.device, DEVICES, "device")
        if self.cpu_threads is not None and self.cpu_threads < 1:
            raise ConfigError(f"cpu_threads must be >= 1 or None, got {self.cpu_threads}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def with_overrides(self, **sections: Any) -> SlamConfig:
        """Copy with fields replaced, e.g. ``with_overrides(head={"kind": "hommlp"}, mode="offline")``."""
        kwargs: dict[str, Any] = {}
        for key, value in sections.items():
            current = getattr(self, key)
            kwargs[key] = replace(current, **value) if isinstance(value, dict) else value
        return replace(self, **kwargs)
