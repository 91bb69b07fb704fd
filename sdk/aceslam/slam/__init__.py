"""The SLAM system by stage (paper §3).

- :mod:`~aceslam.slam.frames` — :class:`Keyframe` (a tracked frame) and :class:`FrameResult` (what is emitted).
- :mod:`~aceslam.slam.tracker` — poses by relocalization against the map, keypoint matches, motion model.
- :mod:`~aceslam.slam.moving` — moving-content masks and the crowd gate.
- :mod:`~aceslam.slam.keyframes` — which tracked frames are usable and which become keyframes.
- :mod:`~aceslam.slam.mapper` — optimisation window, feature sampling, map steps, finalize.
- :mod:`~aceslam.slam.window` — the window and sampling draws as pure functions.
- :mod:`~aceslam.slam.backend` — the keyframe pose graph after the last frame; :mod:`~aceslam.slam.drift`
  the live one for the emitted poses (:mod:`~aceslam.slam.drift_worker`: the same in a child process).
- :mod:`~aceslam.slam.system` — :class:`AceSlam`, the stages around their shared state; the pose source.
- :mod:`~aceslam.slam.loop` — :class:`SlamLoop`, the one loop (mailbox, cycles, finalize) used by
- :mod:`~aceslam.slam.runner` (offline and strict real time over a sequence) and
  :mod:`~aceslam.slam.live` (frames pushed by a network session).

Errors: :class:`~aceslam.slam.live.LiveSlamError` (code ``slam_failed``) derives from
:class:`aceslam.errors.AceSlamError`; bad settings are :class:`~aceslam.errors.ConfigError`.
"""
