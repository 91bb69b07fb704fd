"""Live sources: capture into a CapturedSequence from a fake device, and the RealSense / Record3D
adapters' real code paths against fake ``pyrealsense2`` / ``record3d`` modules (no hardware)."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType, SimpleNamespace

import cv2
import numpy as np
import pytest

from aceslam.errors import InputError
from aceslam.io.camera import Intrinsics
from aceslam.io.sequence import RGBDSequence
from aceslam.io.sources import open_sequence
from aceslam.io.sources.live import (
    DEFAULT_LIVE_FRAMES,
    CapturedSequence,
    RealSenseDevice,
    Record3dDevice,
    open_live,
)
from aceslam.io.synthetic import SyntheticSequence, preset

N = 6  # frames rendered from the tiny synthetic room, looped by the fakes


@pytest.fixture(scope="module")
def synth() -> tuple[Intrinsics, list[np.ndarray], list[np.ndarray]]:
    seq = SyntheticSequence(preset("tiny", num_frames=N))
    frames = [seq.frame(i) for i in range(N)]
    return seq.intrinsics, [f.rgb_HW3 for f in frames], [f.depth_HW for f in frames]


class FakeDevice:
    name = "fake"

    def __init__(self, synth, stamps: list[float] | None = None) -> None:
        self.K, self.rgb, self.depth = synth
        self.stamps = stamps
        self.closed = 0

    def intrinsics(self) -> Intrinsics:
        return self.K

    def frames(self) -> Iterator[tuple[float, np.ndarray, np.ndarray]]:
        i = 0
        while self.stamps is None or i < len(self.stamps):
            t = i / 30 + 100.0 if self.stamps is None else self.stamps[i]
            yield t, self.rgb[i % N], self.depth[i % N]
            i += 1

    def close(self) -> None:
        self.closed += 1


def test_capture_serves_the_frames_as_a_sequence(synth) -> None:
    dev = FakeDevice(synth)
    seen: list[int] = []
    seq = CapturedSequence(dev, max_frames=4, progress=seen.append)
    assert isinstance(seq, RGBDSequence) and seq.name == "live-fake"
    assert len(seq) == 4 and seen == [1, 2, 3, 4] and dev.closed == 1
    assert seq.intrinsics == synth[0] and seq.ground_truth is None
    np.testing.assert_allclose(seq.timestamps_F, 100.0 + np.arange(4) / 30)
    assert seq.duration_s == pytest.approx(4 / 30)
    f = seq.frame(-1)
    assert f.index == 3 and f.timestamp == pytest.approx(100.1)
    np.testing.assert_array_equal(f.rgb_HW3, synth[1][3])
    np.testing.assert_array_equal(f.depth_HW, synth[2][3])
    with pytest.raises(InputError, match="out of range"):
        seq.frame(4)


def test_capture_defaults_drops_repeats_and_ends_with_the_stream(synth) -> None:
    assert len(CapturedSequence(FakeDevice(synth), None)) == DEFAULT_LIVE_FRAMES == 300
    seq = CapturedSequence(FakeDevice(synth, stamps=[1.0, 1.0, 1.1, 1.05, 1.2]), max_frames=10)
    np.testing.assert_allclose(seq.timestamps_F, [1.0, 1.1, 1.2])
    dev = FakeDevice(synth, stamps=[])
    with pytest.raises(InputError, match="fake: no frames captured"):
        CapturedSequence(dev)
    assert dev.closed == 1
    with pytest.raises(InputError, match="max_frames must be positive"):
        CapturedSequence(FakeDevice(synth), max_frames=0)


def test_capture_checks_the_frames_and_closes_the_device(synth) -> None:
    K, rgb, depth = synth
    dev = FakeDevice((K.scaled(2.0), rgb, depth))
    with pytest.raises(InputError, match="frame is 160x120, intrinsics say 320x240"):
        CapturedSequence(dev)
    dev = FakeDevice((K, rgb, [d.astype(np.float64) for d in depth]))
    assert CapturedSequence(dev, 1).frame(0).depth_HW.dtype == np.float32  # converted
    dev = FakeDevice((K, [r[..., :2] for r in rgb], depth))
    with pytest.raises(InputError, match="HxWx3"):
        CapturedSequence(dev)
    assert dev.closed == 1


# --- pyrealsense2 -----------------------------------------------------------------------------

DEPTH_SCALE = 0.00025  # a D4xx in high-accuracy mode: a quarter millimetre a unit


class _Frame:
    def __init__(self, data: np.ndarray | None, t_ms: float = 0.0) -> None:
        self.data, self.t_ms = data, t_ms

    def __bool__(self) -> bool:
        return self.data is not None

    def get_data(self) -> np.ndarray:
        assert self.data is not None
        return self.data

    def get_timestamp(self) -> float:
        return self.t_ms


class _Frameset:
    def __init__(self, color: _Frame, depth: _Frame, aligned: bool = False) -> None:
        self.color, self.depth, self.aligned = color, depth, aligned

    def get_color_frame(self) -> _Frame:
        assert self.aligned, "colour read before align.process"
        return self.color

    def get_depth_frame(self) -> _Frame:
        assert self.aligned, "depth read before align.process"
        return self.depth


def fake_pyrealsense2(synth, n_devices: int = 1, fail_start: bool = False) -> ModuleType:
    K, rgb, depth_m = synth
    rs = ModuleType("pyrealsense2")
    log: list[object] = []
    rs.log = log  # type: ignore[attr-defined]
    rs.stream = SimpleNamespace(color="color", depth="depth")  # type: ignore[attr-defined]
    rs.format = SimpleNamespace(rgb8="rgb8", z16="z16")  # type: ignore[attr-defined]
    raw = [np.round(d / DEPTH_SCALE).astype(np.uint16) for d in depth_m]

    class context:
        def query_devices(self) -> list[str]:
            return ["D435"] * n_devices

    class config:
        def enable_stream(self, *args) -> None:
            log.append(("enable_stream", *args))

    class align:
        def __init__(self, to: str) -> None:
            log.append(("align", to))

        def process(self, fs: _Frameset) -> _Frameset:
            return _Frameset(fs.color, fs.depth, aligned=True)

    profile = SimpleNamespace(
        get_device=lambda: SimpleNamespace(first_depth_sensor=lambda: SimpleNamespace(get_depth_scale=lambda: DEPTH_SCALE)),
        get_stream=lambda s: SimpleNamespace(
            as_video_stream_profile=lambda: SimpleNamespace(
                get_intrinsics=lambda: SimpleNamespace(
                    width=K.width, height=K.height, fx=K.fx, fy=K.fy, ppx=K.cx, ppy=K.cy, coeffs=[0.0] * 5, model="none"
                )
            )
        ),
    )

    class pipeline:
        def __init__(self) -> None:
            self.i = 0

        def start(self, cfg: config) -> SimpleNamespace:
            log.append("start")
            if fail_start:
                raise RuntimeError("Couldn't resolve requests")
            return profile

        def wait_for_frames(self, timeout_ms: int) -> _Frameset:
            i, self.i = self.i, self.i + 1
            if i == 1:  # a frameset without depth: skipped
                return _Frameset(_Frame(rgb[0].copy(), 33.0), _Frame(None))
            color = _Frame(rgb[i % N].copy(), 1000.0 + 33.3 * i)
            return _Frameset(color, _Frame(raw[i % N]))

        def stop(self) -> None:
            log.append("stop")

    rs.context, rs.config, rs.align, rs.pipeline = context, config, align, pipeline  # type: ignore[attr-defined]
    return rs


def test_realsense_device(synth, monkeypatch, tmp_path: Path) -> None:
    rs = fake_pyrealsense2(synth)
    monkeypatch.setitem(sys.modules, "pyrealsense2", rs)
    monkeypatch.chdir(tmp_path)  # no file called "realsense" here
    seq = open_sequence("realsense", max_frames=3)
    assert isinstance(seq, CapturedSequence) and len(seq) == 3 and seq.name == "live-realsense"
    assert rs.log == [
        ("enable_stream", "color", 640, 480, "rgb8", 30),
        ("enable_stream", "depth", 640, 480, "z16", 30),
        "start",
        ("align", "color"),
        "stop",
    ]
    assert seq.intrinsics == synth[0]
    np.testing.assert_allclose(seq.timestamps_F, [1.0, 1.0666, 1.0999])  # frame 1 had no depth
    for k, i in enumerate([0, 2, 3]):
        f = seq.frame(k)
        np.testing.assert_array_equal(f.rgb_HW3, synth[1][i])
        assert f.depth_HW.dtype == np.float32
        np.testing.assert_allclose(f.depth_HW, synth[2][i], atol=DEPTH_SCALE / 2 + 1e-6)


def test_realsense_errors(synth, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "pyrealsense2", fake_pyrealsense2(synth, n_devices=0))
    with pytest.raises(InputError, match="no RealSense device found"):
        RealSenseDevice()
    rs = fake_pyrealsense2(synth, fail_start=True)
    monkeypatch.setitem(sys.modules, "pyrealsense2", rs)
    with pytest.raises(InputError, match="cannot start colour \\+ depth at 640x480 @ 30 fps: Couldn't resolve"):
        RealSenseDevice()
    assert "stop" not in rs.log


# --- record3d ---------------------------------------------------------------------------------


def fake_record3d(synth, n_frames: int = 100, n_devices: int = 1) -> ModuleType:
    """Frames arrive synchronously: reading a frame's last image (confidence) fires the callback
    for the next one, or ``on_stream_stopped`` after ``n_frames``."""
    K, rgb, depth_m = synth
    mod = ModuleType("record3d")
    log: list[str] = []
    mod.log = log  # type: ignore[attr-defined]
    h, w = K.height // 2, K.width // 2  # LiDAR depth is coarser than colour
    small = [d[::2, ::2].copy() for d in depth_m]
    for d in small:
        d[0, 0] = np.nan  # no depth
    conf = np.full((h, w), 2, np.uint8)
    conf[1, 1] = 0  # low confidence

    class Record3DStream:
        @staticmethod
        def get_connected_devices() -> list[SimpleNamespace]:
            return [SimpleNamespace(product_id=4776, udid=f"phone{k}") for k in range(n_devices)]

        def __init__(self) -> None:
            self.i = 0
            self.on_new_frame = self.on_stream_stopped = None

        def connect(self, dev: SimpleNamespace) -> bool:
            log.append(f"connect {dev.udid}")
            self.on_new_frame()
            return True

        def get_rgb_frame(self) -> np.ndarray:
            return rgb[self.i % N]

        def get_depth_frame(self) -> np.ndarray:
            return small[self.i % N]

        def get_confidence_frame(self) -> np.ndarray:
            self.i += 1
            (self.on_new_frame if self.i < n_frames else self.on_stream_stopped)()
            return conf

        def get_intrinsic_mat(self) -> SimpleNamespace:
            return SimpleNamespace(fx=K.fx, fy=K.fy, tx=K.cx, ty=K.cy)

        def disconnect(self) -> None:
            log.append("disconnect")

    mod.Record3DStream = Record3DStream  # type: ignore[attr-defined]
    return mod


def _expected_record3d_depth(d: np.ndarray, K: Intrinsics) -> np.ndarray:
    small = d[::2, ::2].copy()
    small[0, 0] = 0.0
    small[1, 1] = 0.0
    return cv2.resize(small, (K.width, K.height), interpolation=cv2.INTER_NEAREST)


def test_record3d_device(synth, monkeypatch, tmp_path: Path) -> None:
    K = synth[0]
    mod = fake_record3d(synth)
    monkeypatch.setitem(sys.modules, "record3d", mod)
    monkeypatch.chdir(tmp_path)
    seq = open_sequence("record3d", max_frames=4)
    assert isinstance(seq, CapturedSequence) and len(seq) == 4
    assert mod.log == ["connect phone0", "disconnect"]
    assert seq.intrinsics == K
    assert np.all(np.diff(seq.timestamps_F) > 0)  # host clock: no device timestamps
    for i in range(4):
        f = seq.frame(i)
        np.testing.assert_array_equal(f.rgb_HW3, synth[1][i])
        np.testing.assert_array_equal(f.depth_HW, _expected_record3d_depth(synth[2][i], K))
    assert f.depth_HW[0, 0] == 0.0 and f.depth_HW[2, 2] == 0.0


def test_record3d_stream_stopping_ends_the_capture(synth, monkeypatch) -> None:
    mod = fake_record3d(synth, n_frames=3)
    monkeypatch.setitem(sys.modules, "record3d", mod)
    assert len(open_live("record3d", max_frames=10)) == 3
    assert mod.log[-1] == "disconnect"
    monkeypatch.setitem(sys.modules, "record3d", fake_record3d(synth, n_devices=0))
    with pytest.raises(InputError, match="no Record3D device found"):
        Record3dDevice()


@pytest.mark.parametrize("name, package", [("realsense", "pyrealsense2"), ("record3d", "record3d")])
def test_missing_package_names_the_pip_install(name: str, package: str, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, package, None)
    with pytest.raises(InputError, match=f"needs the {package} package: pip install {package}"):
        open_live(name, 5)


def test_open_live_checks_its_arguments() -> None:
    with pytest.raises(InputError, match="unknown live source 'kinect'"):
        open_live("kinect")
    with pytest.raises(InputError, match="max_frames must be positive"):
        open_live("realsense", 0)
