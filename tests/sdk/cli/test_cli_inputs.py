"""``aceslam run --input PATH`` end to end on every recorded source kind (TUM, 7-Scenes, ScanNet,
Replica, RealSense ``.bag``, Record3D ``.r3d``), each written in its real on-disk format from a
rendered synthetic room, with the estimate checked against the scene's true poses; a 7-Scenes
folder and the same frames in TUM layout give the same ATE; bad input is a one-line error, exit 2."""

from __future__ import annotations

import json
import shutil
import sys
import zipfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest

from aceslam.cli import app
from aceslam.eval.ate import ate_rmse
from aceslam.geometry import make_pose, matrix_to_quat_xyzw, rotation_exp
from aceslam.io.camera import Intrinsics
from aceslam.io.synthetic import SyntheticSequence, preset
from aceslam.io.trajectory import Trajectory, read_tum_trajectory
from aceslam.io.tum import write_tum_sequence

# the writers of the reader tests (tests/sdk/io is on sys.path only when its tests were collected)
IO_TESTS = Path(__file__).resolve().parents[1] / "io"
if str(IO_TESTS) not in sys.path:
    sys.path.insert(0, str(IO_TESTS))
import source_files as sf  # noqa: E402

#: map steps of the final refit: the runs check tracking and the outputs, not the finalized map
#: (the default 4000 take ~50 s on a 2-core CPU; 100 keep a run at ~10 s)
FINALIZE_STEPS = 100
N = 16  # frames of the 320x240 sources
W, H, F = 320, 240, 262.5  # colour camera of the 320x240 sources (the demo's 525 px at 640x480, halved)
N_7S = 14  # frames of the 640x480 7-Scenes sequence
#: keyframe ATE bound against the true poses (measured ~0.8-1.5 cm on these 12-16 frame runs)
MAX_ATE_M = 0.05
#: the RealSense depth camera in the colour camera: a D435-like 15 mm baseline and a small tilt
COLOR_FROM_DEPTH = make_pose(rotation_exp(np.array([0.0, 0.01, 0.0])), np.array([-0.015, 0.0, 0.0]))
BAG_T0 = 1700000000.0  # the bag writer's header stamps: BAG_T0 + i / 30


@dataclass
class Scene:
    """Rendered frames of one synthetic camera: colour, depth (m), world_from_cam, intrinsics."""

    seq: SyntheticSequence
    rgb_NHW3: np.ndarray
    depth_NHW: np.ndarray
    world_from_cam_N44: np.ndarray
    K: Intrinsics


def _render(n: int, w: int, h: int, f: float, views_N44: np.ndarray | None = None) -> Scene:
    """The demo room at ``w x h`` (focal ``f``); ``views_N44`` renders from other camera poses."""
    seq = SyntheticSequence(preset("demo", num_frames=n, width=w, height=h, fx=f, fy=f, seed=0))
    poses = seq.ground_truth.world_from_cam_F44
    if views_N44 is None:
        frames = [seq.frame(i) for i in range(n)]
        rgb, depth = np.stack([x.rgb_HW3 for x in frames]), np.stack([x.depth_HW for x in frames])
    else:
        rendered = [seq._render(T, []) for T in views_N44]
        rgb, depth, poses = np.stack([r[0] for r in rendered]), np.stack([r[1] for r in rendered]), views_N44
    assert np.all(depth > 0.1) and depth.max() < 9.0  # a closed room: depth everywhere
    return Scene(seq, rgb, depth, poses, seq.intrinsics)


@pytest.fixture(scope="module")
def scene() -> Scene:
    return _render(N, W, H, F)


@pytest.fixture(scope="module")
def half_depth(scene: Scene) -> Scene:
    """The same views at 160x120 (focal halved): the lower-resolution depth of ScanNet and .r3d."""
    half = _render(N, W // 2, H // 2, F / 2)
    np.testing.assert_allclose(half.world_from_cam_N44, scene.world_from_cam_N44)
    return half


@pytest.fixture(scope="module")
def scene_7s() -> Scene:
    """The room as the 7-Scenes Kinect sees it: 640x480, f = 585 (the reader's fixed intrinsics)."""
    return _render(N_7S, 640, 480, 585.0)


@pytest.fixture
def fast_finalize(monkeypatch) -> None:
    config_from_args = app._config_from_args
    monkeypatch.setattr(
        app, "_config_from_args", lambda args: config_from_args(args).with_overrides(finalize={"steps": FINALIZE_STEPS})
    )


# -- writers in the sources' on-disk formats, from the rendered frames --------------------------


def _mm(depth_NHW: np.ndarray) -> np.ndarray:
    return np.clip(np.round(depth_NHW * 1000.0), 0, 65534).astype(np.uint16)


def write_seven_scenes(folder: Path, s: Scene) -> Path:
    folder.mkdir(parents=True)
    for i, depth in enumerate(_mm(s.depth_NHW)):
        stem = f"frame-{i:06d}"
        sf._write(folder / f"{stem}.color.png", sf._bgr(s.rgb_NHW3[i]))
        sf._write(folder / f"{stem}.depth.png", depth)
        (folder / f"{stem}.pose.txt").write_text(sf._matrix_text(s.world_from_cam_N44[i]))
    return folder


def _k_44(K: Intrinsics) -> np.ndarray:
    return np.array([[K.fx, 0, K.cx, 0], [0, K.fy, K.cy, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def write_scannet(folder: Path, color: Scene, depth: Scene) -> Path:
    """A SensReader export whose colour JPEGs are larger than the depth grid (the reader resizes them)."""
    for sub in ("color", "depth", "pose", "intrinsic"):
        (folder / sub).mkdir(parents=True)
    for i, d in enumerate(_mm(depth.depth_NHW)):
        sf._write(folder / "color" / f"{i}.jpg", sf._bgr(color.rgb_NHW3[i]))
        sf._write(folder / "depth" / f"{i}.png", d)
        (folder / "pose" / f"{i}.txt").write_text(sf._matrix_text(depth.world_from_cam_N44[i]))
    (folder / "intrinsic" / "intrinsic_depth.txt").write_text(sf._matrix_text(_k_44(depth.K)))
    (folder / "intrinsic" / "intrinsic_color.txt").write_text(sf._matrix_text(_k_44(color.K)))
    return folder


def write_replica(folder: Path, s: Scene) -> Path:
    (folder / "results").mkdir(parents=True)
    depth = np.clip(np.round(s.depth_NHW * 6553.5), 0, 65535).astype(np.uint16)
    for i in range(len(depth)):
        sf._write(folder / "results" / f"frame{i:06d}.jpg", sf._bgr(s.rgb_NHW3[i]))
        sf._write(folder / "results" / f"depth{i:06d}.png", depth[i])
    (folder / "traj.txt").write_text("".join(" ".join(f"{v:.17g}" for v in T.ravel()) + "\n" for T in s.world_from_cam_N44))
    K = s.K
    cam = {"w": K.width, "h": K.height, "fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy, "scale": 6553.5}
    (folder / "cam_params.json").write_text(json.dumps({"camera": cam}))
    return folder


def write_bag(path: Path, color: Scene, depth: Scene) -> Path:
    """librealsense's topic layout (source_files' writer): colour, raw depth from the depth camera
    (other intrinsics, offset by ``COLOR_FROM_DEPTH``), its tf, 1 mm depth units."""
    Kc, Kd = color.K, depth.K
    spec = sf.BagSpec(
        n=len(color.rgb_NHW3),
        color_hw=(Kc.height, Kc.width),
        depth_hw=(Kd.height, Kd.width),
        K_color=(Kc.fx, Kc.fy, Kc.cx, Kc.cy),
        K_depth=(Kd.fx, Kd.fy, Kd.cx, Kd.cy),
        color_from_depth=COLOR_FROM_DEPTH,
        depth_units=0.001,
    )
    with pytest.MonkeyPatch.context() as mp:  # the writer draws its colour images from smooth_rgb
        mp.setattr(sf, "smooth_rgb", lambda n, h, w, seed=0: color.rgb_NHW3)
        written = sf.write_realsense_bag(path, spec, _mm(depth.depth_NHW))
    assert written.rgb_NHW3 is color.rgb_NHW3
    return path


ARKIT_FROM_CV_44 = np.diag([1.0, -1.0, -1.0, 1.0])  # y and z flipped


def write_r3d(path: Path, color: Scene, depth: Scene) -> Path:
    """A Record3D export: colour JPEGs, lower-resolution LZFSE float32 depth and confidence, ARKit poses."""
    import lzfse

    K = color.K
    dh, dw = depth.depth_NHW.shape[1:]
    world_from_arkit = color.world_from_cam_N44 @ ARKIT_FROM_CV_44
    meta = {
        "w": K.width,
        "h": K.height,
        "dw": int(dw),
        "dh": int(dh),
        "fps": 30,
        "K": np.array([[K.fx, 0, K.cx], [0, K.fy, K.cy], [0, 0, 1]]).T.ravel().tolist(),  # column-major
        "poses": [[*matrix_to_quat_xyzw(T[:3, :3]), *T[:3, 3]] for T in world_from_arkit],
    }
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("metadata", json.dumps(meta))
        for i in range(len(color.rgb_NHW3)):
            ok, jpg = cv2.imencode(".jpg", sf._bgr(color.rgb_NHW3[i]), [cv2.IMWRITE_JPEG_QUALITY, 95])
            assert ok
            z.writestr(f"rgbd/{i}.jpg", jpg.tobytes())
            z.writestr(f"rgbd/{i}.depth", lzfse.compress(depth.depth_NHW[i].astype(np.float32).tobytes()))
            z.writestr(f"rgbd/{i}.conf", lzfse.compress(np.full((dh, dw), 2, np.uint8).tobytes()))
    return path


# -- running the CLI ----------------------------------------------------------------------------


def _run(path: Path, out: Path, capsys, *extra: str) -> dict:
    """``aceslam run --input PATH`` offline; asserts exit 0 and the outputs; returns summary.json."""
    argv = ["run", "--input", str(path), "--out", str(out), "--mode", "offline", "--no-progress", *extra]
    code = app.main(argv)
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "Traceback" not in captured.err
    for name in ("trajectory.txt", "online_trajectory.txt", "map.acemap", "summary.json"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    return json.loads((out / "summary.json").read_text())


def _keyframe_ate(out: Path, reference: Trajectory) -> float:
    """ATE of the run's keyframe trajectory.txt against ``reference`` (the run's stamps)."""
    est = read_tum_trajectory(out / "trajectory.txt")
    assert len(est) >= 3
    return ate_rmse(reference, est).rmse_m


def _check_against_ground_truth(summary: dict, out: Path, scene: Scene, n: int) -> None:
    assert summary["frames_total"] == summary["frames_processed"] == n
    assert summary["keyframes"] >= 3
    ate = summary["ate_rmse_m"]
    assert ate is not None and np.isfinite(ate) and ate < MAX_ATE_M, ate
    # and by hand, against the poses the frames were rendered from (not the reader's ground truth)
    truth = Trajectory(np.arange(n) / 30.0, scene.world_from_cam_N44[:n])
    assert _keyframe_ate(out, truth) == pytest.approx(ate, abs=1e-4)


@pytest.mark.slow
def test_tum_folder(scene: Scene, tmp_path: Path, capsys, fast_finalize) -> None:
    folder = write_tum_sequence(scene.seq, tmp_path / "tum")
    _check_against_ground_truth(_run(folder, tmp_path / "out", capsys), tmp_path / "out", scene, N)


@pytest.mark.slow
def test_scannet_export(scene: Scene, half_depth: Scene, tmp_path: Path, capsys, fast_finalize) -> None:
    folder = write_scannet(tmp_path / "scene0000_00", scene, half_depth)
    summary = _run(folder, tmp_path / "out", capsys)
    _check_against_ground_truth(summary, tmp_path / "out", half_depth, N)


@pytest.mark.slow
def test_replica_folder(scene: Scene, tmp_path: Path, capsys, fast_finalize) -> None:
    folder = write_replica(tmp_path / "Replica" / "room0", scene)
    _check_against_ground_truth(_run(folder, tmp_path / "out", capsys), tmp_path / "out", scene, N)


@pytest.mark.slow
def test_realsense_bag(scene: Scene, tmp_path: Path, capsys, fast_finalize) -> None:
    """Depth from an offset lower-resolution camera, registered to colour by the reader."""
    pytest.importorskip("rosbags")
    depth_cam = _render(N, W // 2, H // 2, F / 2, views_N44=scene.world_from_cam_N44 @ COLOR_FROM_DEPTH)
    path = write_bag(tmp_path / "room.bag", scene, depth_cam)
    out = tmp_path / "out"
    summary = _run(path, out, capsys)
    assert summary["frames_total"] == summary["frames_processed"] == N
    assert summary["ate_rmse_m"] is None  # a recording has no ground truth
    ate = _keyframe_ate(out, Trajectory(BAG_T0 + np.arange(N) / 30.0, scene.world_from_cam_N44))
    assert ate < MAX_ATE_M, ate


@pytest.mark.slow
def test_record3d_r3d(scene: Scene, half_depth: Scene, tmp_path: Path, capsys, fast_finalize) -> None:
    pytest.importorskip("lzfse")
    from aceslam.io.sources.record3d import Record3dSequence

    path = write_r3d(tmp_path / "room.r3d", scene, half_depth)
    reference = Record3dSequence(path).reference_trajectory  # ARKit's poses, in OpenCV camera axes
    assert reference is not None
    np.testing.assert_allclose(reference.world_from_cam_F44, scene.world_from_cam_N44, atol=1e-9)
    out = tmp_path / "out"
    summary = _run(path, out, capsys)
    assert summary["frames_total"] == summary["frames_processed"] == N
    assert summary["ate_rmse_m"] is None  # ARKit's poses are not ground truth
    ate = _keyframe_ate(out, reference)
    assert ate < MAX_ATE_M, ate


@pytest.mark.slow
def test_seven_scenes_folder_gives_the_ate_of_the_same_frames_in_tum_layout(
    scene_7s: Scene, tmp_path: Path, capsys, fast_finalize
) -> None:
    from aceslam.io.sources import open_sequence

    folder = write_seven_scenes(tmp_path / "chess" / "seq-01", scene_7s)
    native = _run(folder, tmp_path / "out-7s", capsys)
    _check_against_ground_truth(native, tmp_path / "out-7s", scene_7s, N_7S)
    seven = open_sequence(folder)
    tum = write_tum_sequence(seven, tmp_path / "chess-seq-01-tum")
    assert (tum / "groundtruth.txt").is_file()
    as_tum = open_sequence(tum)
    assert as_tum.intrinsics == seven.intrinsics and len(as_tum) == N_7S
    for i in (0, N_7S - 1):  # the very same frames (colour lossless, mm depth exact at 5000/m)
        a, b = seven.frame(i), as_tum.frame(i)
        np.testing.assert_array_equal(a.rgb_HW3, b.rgb_HW3)
        np.testing.assert_allclose(a.depth_HW, b.depth_HW, atol=1e-6)
    converted = _run(tum, tmp_path / "out-tum", capsys)
    _check_against_ground_truth(converted, tmp_path / "out-tum", scene_7s, N_7S)
    # within 1 cm, not equal: the keyframe rule's 0.1 s interval is exactly 3 frames at 30 Hz, and the
    # TUM stamps (6 decimals) fall on the other side of it than index / 30 now and then
    assert abs(native["ate_rmse_m"] - converted["ate_rmse_m"]) < 0.01, (native["ate_rmse_m"], converted["ate_rmse_m"])


@pytest.mark.slow
def test_scannet_export_without_poses_runs_without_ground_truth(
    scene: Scene, half_depth: Scene, tmp_path: Path, capsys, fast_finalize
) -> None:
    """No ``pose/`` folder: the reader has no ground truth, and the run reports no ATE."""
    folder = write_scannet(tmp_path / "scene0000_00", scene, half_depth)
    shutil.rmtree(folder / "pose")
    summary = _run(folder, tmp_path / "out", capsys, "--max-frames", "6")
    assert summary["frames_total"] == 6
    assert summary["ate_rmse_m"] is None and summary["online_ate_rmse_m"] is None


# -- bad input: one line on stderr, exit 2 ------------------------------------------------------


def _one_line(err: str) -> str:
    lines = [line for line in err.strip().splitlines() if line]
    assert len(lines) == 1 and lines[0].startswith("error:") and "Traceback" not in err, err
    return lines[0]


def _bad_input(path: Path | str, tmp_path: Path, capsys, *extra: str) -> str:
    code = app.main(["run", "--input", str(path), "--out", str(tmp_path / "out"), "--no-progress", *extra])
    captured = capsys.readouterr()
    assert code == 2, captured
    return _one_line(captured.err)


def test_bag_without_a_depth_stream(tmp_path: Path, capsys) -> None:
    pytest.importorskip("rosbags")
    sf.write_realsense_bag(tmp_path / "colour-only.bag", sf.BagSpec(n=3, with_depth=False))
    assert "no depth stream" in _bad_input(tmp_path / "colour-only.bag", tmp_path, capsys)


def test_truncated_bag(tmp_path: Path, capsys) -> None:
    pytest.importorskip("rosbags")
    path = tmp_path / "cut.bag"
    sf.write_realsense_bag(path, sf.BagSpec(n=3))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    assert "cut.bag" in _bad_input(path, tmp_path, capsys)


def test_truncated_r3d(tmp_path: Path, capsys) -> None:
    pytest.importorskip("lzfse")
    path = tmp_path / "cut.r3d"
    sf.write_r3d(path, n=3)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    assert "truncated" in _bad_input(path, tmp_path, capsys)


@pytest.mark.parametrize("mode", ["offline", "realtime"])
def test_r3d_with_a_corrupt_depth_frame_fails_mid_run(mode: str, tmp_path: Path, capsys, fast_finalize) -> None:
    """The archive opens, but the last frame's depth is cut short (realtime mode may skip any other
    frame, never the last): the error surfaces from the SLAM loop (its extraction thread in realtime)."""
    pytest.importorskip("lzfse")
    import lzfse

    good, path = tmp_path / "good.r3d", tmp_path / "bad.r3d"
    sf.write_r3d(good, n=4)
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(path, "w") as dst:
        for name in src.namelist():
            data = src.read(name)
            if name == "rgbd/3.depth":
                data = lzfse.compress(lzfse.decompress(data))[:-9]
            dst.writestr(name, data)
    line = _bad_input(path, tmp_path, capsys, "--mode", mode)
    assert "rgbd/3.depth" in line


def test_seven_scenes_folder_without_poses(tmp_path: Path, capsys) -> None:
    """7-Scenes ships a pose per frame: a missing one is an error, not a run without ground truth."""
    folder = tmp_path / "chess" / "seq-01"
    sf.write_seven_scenes(folder, n=2)
    for p in folder.glob("*.pose.txt"):
        p.unlink()
    assert "pose file missing" in _bad_input(folder, tmp_path, capsys)


def test_scannet_export_with_a_missing_pose_file(tmp_path: Path, capsys) -> None:
    folder = tmp_path / "scene0000_00"
    sf.write_scannet(folder, n=3)
    (folder / "pose" / "1.txt").unlink()
    assert "1.txt" in _bad_input(folder, tmp_path, capsys)


def test_replica_folder_without_traj_is_not_recognised(tmp_path: Path, capsys) -> None:
    """traj.txt is what marks a Replica folder: without it the folder is of no known kind."""
    folder = tmp_path / "room0"
    sf.write_replica(folder, n=2)
    (folder / "traj.txt").unlink()
    line = _bad_input(folder, tmp_path, capsys)
    assert "not a recognised RGB-D folder" in line and "traj.txt" in line


def test_unknown_folder_lists_the_supported_kinds(tmp_path: Path, capsys) -> None:
    from aceslam.io.sources import SUPPORTED_KINDS

    folder = tmp_path / "photos"
    folder.mkdir()
    (folder / "IMG_0001.jpg").write_bytes(b"\xff\xd8")
    line = _bad_input(folder, tmp_path, capsys)
    assert "photos" in line and all(kind in line for kind in SUPPORTED_KINDS), line


def test_unknown_file_kind(tmp_path: Path, capsys) -> None:
    path = tmp_path / "room.mp4"
    path.write_bytes(b"\0" * 16)
    line = _bad_input(path, tmp_path, capsys)
    assert "room.mp4" in line and ".bag" in line and ".r3d" in line


@pytest.mark.parametrize("name, package", [("realsense", "pyrealsense2"), ("record3d", "record3d")])
def test_live_device_names_are_a_one_line_error_naming_the_package(
    name: str, package: str, tmp_path: Path, capsys, monkeypatch
) -> None:
    monkeypatch.chdir(tmp_path)  # no file or folder of that name here
    monkeypatch.setitem(sys.modules, package, None)  # the device package is not importable
    assert package in _bad_input(name, tmp_path, capsys)
