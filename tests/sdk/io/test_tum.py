"""TUM-layout reader and writer: round trip, association, intrinsics, errors, real data."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from aceslam.errors import InputError, SequenceError
from aceslam.geometry import make_pose
from aceslam.io.camera import Intrinsics, RGBDFrame
from aceslam.io.sequence import RGBDSequence
from aceslam.io.trajectory import Trajectory
from aceslam.io.tum import TumSequence, read_camera_txt, standard_tum_intrinsics, write_tum_sequence

DATA = Path(__file__).resolve().parents[3].parent / "shared" / "data"
W, H = 32, 24


class FakeSequence(RGBDSequence):
    """Random images at 30 Hz, camera moving along x, depth in [0.3, 6] m with some invalid pixels."""

    name = "fake"

    def __init__(self, n: int = 8, dist: tuple[float, ...] = (), with_gt: bool = True) -> None:
        rng = np.random.default_rng(0)
        self._K = Intrinsics(W, H, 30.0, 31.0, 15.5, 11.5, dist)
        self._t = 1000.0 + np.arange(n) / 30.0
        self.rgb = rng.integers(0, 256, (n, H, W, 3), dtype=np.uint8)
        self.depth = rng.uniform(0.3, 6.0, (n, H, W)).astype(np.float32)
        self.depth[:, 0, :5] = 0.0
        poses = np.stack([make_pose(np.eye(3), [0.1 * i, 0.0, 0.02 * i]) for i in range(n)])
        self._gt = Trajectory(self._t.copy(), poses) if with_gt else None

    @property
    def intrinsics(self) -> Intrinsics:
        return self._K

    @property
    def timestamps_F(self) -> np.ndarray:
        return self._t

    @property
    def ground_truth(self) -> Trajectory | None:
        return self._gt

    def frame(self, i: int) -> RGBDFrame:
        return RGBDFrame(i, float(self._t[i]), self.rgb[i], self.depth[i])


@pytest.fixture
def fake() -> FakeSequence:
    return FakeSequence()


@pytest.fixture
def folder(tmp_path: Path, fake: FakeSequence) -> Path:
    return write_tum_sequence(fake, tmp_path / "seq")


def _rewrite_list(path: Path, edit) -> None:
    lines = [ln for ln in path.read_text().splitlines() if not ln.startswith("#")]
    rows = [ln.split() for ln in lines]
    path.write_text("\n".join(f"{t} {f}" for t, f in edit(rows)) + "\n")


def test_round_trip(folder: Path, fake: FakeSequence) -> None:
    seq = TumSequence(folder)
    assert len(seq) == len(fake)
    assert seq.intrinsics == fake.intrinsics
    assert seq.depth_scale == 5000.0
    np.testing.assert_allclose(seq.timestamps_F, fake.timestamps_F, atol=1e-6)
    for i in (0, len(seq) - 1):
        f = seq.frame(i)
        assert f.rgb_HW3.dtype == np.uint8 and f.depth_HW.dtype == np.float32
        np.testing.assert_array_equal(f.rgb_HW3, fake.rgb[i])
        assert np.max(np.abs(f.depth_HW - fake.depth[i])) <= 1e-4 + 1e-6  # 0.2 mm steps, rounded
        assert np.all(f.depth_HW[0, :5] == 0)
    gt = seq.ground_truth
    assert gt is not None and len(gt) == len(fake)
    np.testing.assert_allclose(gt.world_from_cam_F44, fake.ground_truth.world_from_cam_F44, atol=1e-6)


def test_round_trip_distortion_and_jpeg(tmp_path: Path) -> None:
    fake = FakeSequence(n=3, dist=(0.1, -0.2, 0.001, 0.002, 0.3), with_gt=False)
    folder = write_tum_sequence(fake, tmp_path / "s", jpeg=True, max_frames=2)
    assert len(read_camera_txt(folder / "camera.txt")[0].dist) == 5
    seq = TumSequence(folder)
    assert len(seq) == 2 and seq.ground_truth is None
    assert seq.intrinsics.dist == pytest.approx(fake.intrinsics.dist)
    assert seq.frame(1).rgb_HW3.shape == (H, W, 3)
    assert not (folder / "groundtruth.txt").exists()


def test_association_jitter_and_missing_depth(folder: Path, fake: FakeSequence) -> None:
    jitter = [0.008, -0.012, 0.015, -0.004, 0.0, 0.019, -0.007, 0.011]

    def edit(rows):
        out = [(f"{float(t) + j:.6f}", f) for (t, f), j in zip(rows, jitter)]
        del out[3]  # frame 3 loses its depth
        out.append((f"{float(rows[-1][0]) + 0.5:.6f}", rows[-1][1]))  # far from any colour frame
        return out

    _rewrite_list(folder / "depth.txt", edit)
    seq = TumSequence(folder)
    kept = [i for i in range(len(fake)) if i != 3]
    assert len(seq) == len(kept)
    np.testing.assert_allclose(seq.timestamps_F, fake.timestamps_F[kept], atol=1e-6)
    for k, i in enumerate(kept):
        f = seq.frame(k)
        assert np.max(np.abs(f.depth_HW - fake.depth[i])) <= 1.1e-4
        np.testing.assert_array_equal(f.rgb_HW3, fake.rgb[i])


def test_max_frames_and_gt_kept_whole(folder: Path, fake: FakeSequence) -> None:
    seq = TumSequence(folder, max_frames=3)
    assert len(seq) == 3
    assert len(seq.ground_truth) == len(fake)
    with pytest.raises(InputError):
        TumSequence(folder, max_frames=0)
    with pytest.raises(InputError, match="out of range"):
        seq.frame(3)


def test_standard_intrinsics_by_folder_name(tmp_path: Path) -> None:
    fr1 = standard_tum_intrinsics("rgbd_dataset_freiburg1_desk")
    assert (fr1.fx, fr1.fy, fr1.cx, fr1.cy) == (517.3, 516.5, 318.6, 255.3)
    assert fr1.dist == (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)
    fr2 = standard_tum_intrinsics("tum_fr2_xyz")
    assert (fr2.fx, fr2.fy, fr2.cx, fr2.cy) == (520.9, 521.0, 325.1, 249.7)
    fr3 = standard_tum_intrinsics("rgbd_dataset_freiburg3_long_office_household")
    assert (fr3.fx, fr3.fy, fr3.cx, fr3.cy) == (535.4, 539.2, 320.1, 247.6) and not fr3.has_distortion
    assert standard_tum_intrinsics("my_room") is None
    assert standard_tum_intrinsics("fr12") is None


def test_no_camera_txt_uses_folder_name(tmp_path: Path) -> None:
    big = FakeSequence(n=2)
    folder = write_tum_sequence(big, tmp_path / "rgbd_dataset_freiburg3_x")
    (folder / "camera.txt").unlink()
    seq = TumSequence(folder)
    assert seq.intrinsics.fx == 535.4 and seq.depth_scale == 5000.0
    with pytest.raises(SequenceError, match="640x480"):  # the 32x24 images don't fit the camera
        seq.frame(0)
    renamed = folder.rename(tmp_path / "room")
    with pytest.raises(SequenceError, match="camera.txt"):
        TumSequence(renamed)


def _expect(folder: Path, match: str, *, frame: bool = False) -> None:
    with pytest.raises(SequenceError, match=match) as info:
        seq = TumSequence(folder)
        if frame:
            seq.frame(0)
    assert "\n" not in str(info.value)


def test_missing_folder_and_lists(tmp_path: Path, folder: Path) -> None:
    _expect(tmp_path / "nope", "not found")
    (folder / "depth.txt").unlink()
    _expect(folder, "depth.txt")
    (folder / "rgb.txt").unlink()
    _expect(folder, "rgb.txt")


def test_empty_and_no_depth(folder: Path) -> None:
    (folder / "depth.txt").write_text("# nothing\n")
    _expect(folder, "no depth")
    (folder / "depth.txt").write_text("5.0 depth/x.png\n")
    _expect(folder, "no depth")
    (folder / "rgb.txt").write_text("# timestamp filename\n")
    _expect(folder, "empty")


def test_bad_lines(folder: Path) -> None:
    (folder / "rgb.txt").write_text("abc rgb/x.png\n")
    _expect(folder, r"rgb.txt:1")
    (folder / "rgb.txt").write_text("1.0\n")
    _expect(folder, r"rgb.txt:1")


def test_bad_camera_txt(folder: Path) -> None:
    (folder / "camera.txt").write_text("# w h\n32 24 30 31 15.5 11.5\n")
    _expect(folder, "7 or 12 numbers")
    (folder / "camera.txt").write_text("32 24 -30 31 15.5 11.5 5000\n")
    _expect(folder, "camera.txt")
    (folder / "camera.txt").write_text("32 24 30 31 15.5 x 5000\n")
    _expect(folder, "not a number")


def test_missing_and_unreadable_images(folder: Path) -> None:
    name = sorted((folder / "rgb").iterdir())[0]
    name.write_bytes(b"not an image")
    _expect(folder, name.name, frame=True)
    name.unlink()
    _expect(folder, "not found")


def test_depth_not_16_bit(folder: Path) -> None:
    d = sorted((folder / "depth").iterdir())[0]
    cv2.imwrite(str(d), np.zeros((H, W), np.uint8))
    _expect(folder, "16-bit", frame=True)


def test_size_mismatches(folder: Path) -> None:
    d = sorted((folder / "depth").iterdir())[0]
    cv2.imwrite(str(d), np.zeros((H + 2, W), np.uint16))
    _expect(folder, "depth", frame=True)
    cv2.imwrite(str(d), np.zeros((H, W), np.uint16))
    (folder / "camera.txt").write_text("64 48 30 31 15.5 11.5 5000\n")
    _expect(folder, "64x48", frame=True)


@pytest.mark.data
def test_real_tum_fr1_rpy() -> None:
    folder = DATA / "tum_fr1_rpy"
    if not folder.is_dir():
        pytest.skip(f"{folder} absent")
    seq = TumSequence(folder)
    assert len(seq) > 0 and np.all(np.diff(seq.timestamps_F) > 0)
    assert seq.intrinsics.fx == 517.3 and seq.intrinsics.width == 640
    f = seq.frame(len(seq) // 2)
    assert f.rgb_HW3.shape == (480, 640, 3) and f.depth_HW.shape == (480, 640)
    valid = f.depth_HW[f.depth_HW > 0]
    assert valid.size > 0.3 * f.depth_HW.size
    assert 0.2 < float(np.median(valid)) < 8.0
    gt = seq.ground_truth
    assert gt is not None and len(gt) > len(seq)
    assert gt.timestamps_F[0] <= seq.timestamps_F[0] + 1.0
