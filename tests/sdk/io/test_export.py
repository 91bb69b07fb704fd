"""nerfstudio and COLMAP exports of a run folder, read back with the tools' own readers (nerfstudio's
dataparser, pycolmap)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from test_tum import FakeSequence

from aceslam.errors import InputError
from aceslam.geometry import invert_pose
from aceslam.io.export import GL_FROM_CV_CAM_44, export_colmap, export_nerfstudio, load_run_keyframes
from aceslam.io.trajectory import Trajectory, write_tum_trajectory
from aceslam.io.tum import write_tum_sequence

KEYFRAMES = [0, 3, 5]


@pytest.fixture
def run_dir(tmp_path: Path) -> Path:
    """A run folder as ``aceslam demo`` leaves it: trajectory.txt, summary.json, points.ply, frames."""
    fake = FakeSequence(n=6)
    run = tmp_path / "run"
    write_tum_sequence(fake, run / "fake-seq")
    assert fake.ground_truth is not None
    T = fake.ground_truth.world_from_cam_F44[KEYFRAMES]
    write_tum_trajectory(run / "trajectory.txt", Trajectory(fake.timestamps_F[KEYFRAMES], T))
    (run / "summary.json").write_text(json.dumps({"sequence": "fake-seq"}))
    (run / "points.ply").write_bytes(b"ply\n")
    return run


def test_keyframes_match_their_frames(run_dir: Path) -> None:
    kf = load_run_keyframes(run_dir)
    assert kf.frame_indices_K.tolist() == KEYFRAMES
    assert kf.image_name(1) == "frame_000003.png"


def test_nerfstudio(run_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "ns"
    meta = json.loads(export_nerfstudio(run_dir, out).read_text())
    seq = load_run_keyframes(run_dir).sequence
    K = seq.intrinsics
    assert (meta["fl_x"], meta["fl_y"], meta["cx"], meta["cy"], meta["w"], meta["h"]) == (
        K.fx,
        K.fy,
        K.cx + 0.5,
        K.cy + 0.5,
        K.width,
        K.height,
    )
    assert meta["camera_model"] == "OPENCV" and "k1" not in meta and meta["ply_file_path"] == "points.ply"
    assert (out / "points.ply").read_bytes() == b"ply\n"
    gt = seq.ground_truth
    assert gt is not None and len(meta["frames"]) == 3
    for frame, i in zip(meta["frames"], KEYFRAMES):
        c2w_gl = np.asarray(frame["transform_matrix"])
        np.testing.assert_allclose(c2w_gl @ GL_FROM_CV_CAM_44, gt.world_from_cam_F44[i], atol=1e-6)
        # nerfstudio cameras look along -z: the OpenCV viewing direction
        np.testing.assert_allclose(-c2w_gl[:3, 2], gt.world_from_cam_F44[i][:3, 2], atol=1e-6)
        rgb = cv2.cvtColor(cv2.imread(str(out / frame["file_path"])), cv2.COLOR_BGR2RGB)
        np.testing.assert_array_equal(rgb, seq.frame(i).rgb_HW3)
        depth_mm = cv2.imread(str(out / frame["depth_file_path"]), cv2.IMREAD_UNCHANGED)
        assert depth_mm.dtype == np.uint16
        np.testing.assert_allclose(depth_mm / 1000.0, seq.frame(i).depth_HW, atol=5e-4)


#: nerfstudio's dataparser, installed by ``scripts/install.sh dev`` beside the venv's site-packages
NERFSTUDIO_PARSER = Path(sys.prefix) / "nerfstudio-parser"
_PARSE = """
import json, sys
from pathlib import Path
from nerfstudio.data.dataparsers.nerfstudio_dataparser import NerfstudioDataParserConfig
# as exported: no re-orientation, re-centring or re-scaling, every frame in the split
config = NerfstudioDataParserConfig(
    data=Path(sys.argv[1]), downscale_factor=1, orientation_method="none", center_method="none",
    auto_scale_poses=False, scale_factor=1.0, train_split_fraction=1.0, load_3D_points=False,
)
out = config.setup().get_dataparser_outputs("train")
c = out.cameras
print(json.dumps({
    "images": [str(p) for p in out.image_filenames],
    "depths": [str(p) for p in out.metadata["depth_filenames"]],
    "depth_unit_scale": out.metadata["depth_unit_scale_factor"],
    "K": [[c.fx[i].item(), c.fy[i].item(), c.cx[i].item(), c.cy[i].item()] for i in range(len(c))],
    "size": [[c.width[i].item(), c.height[i].item()] for i in range(len(c))],
    "type": [c.camera_type[i].item() for i in range(len(c))],
    "distortion": c.distortion_params.tolist(),
    "camera_to_worlds": c.camera_to_worlds.tolist(),
}))
"""


def _nerfstudio_reads(folder: Path) -> dict:
    """nerfstudio's own dataparser on an export folder, in a subprocess (its modules stay out of ours)."""
    if not (NERFSTUDIO_PARSER / "nerfstudio").is_dir():
        pytest.skip(f"nerfstudio's parser is not installed in {NERFSTUDIO_PARSER} (scripts/install.sh dev)")
    env = {**os.environ, "PYTHONPATH": str(NERFSTUDIO_PARSER)}
    done = subprocess.run([sys.executable, "-c", _PARSE, str(folder)], capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_nerfstudio_dataparser_reads_the_export(run_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "ns"
    meta = json.loads(export_nerfstudio(run_dir, out).read_text())
    got = _nerfstudio_reads(out)
    assert [Path(p) for p in got["images"]] == [out / f["file_path"] for f in meta["frames"]]
    assert [Path(p) for p in got["depths"]] == [out / f["depth_file_path"] for f in meta["frames"]]
    assert got["depth_unit_scale"] == pytest.approx(1e-3)  # our depth PNGs are millimetres
    assert got["K"] == [[meta["fl_x"], meta["fl_y"], meta["cx"], meta["cy"]]] * 3
    assert got["size"] == [[meta["w"], meta["h"]]] * 3
    assert got["type"] == [1] * 3  # CameraType.PERSPECTIVE (OPENCV)
    ours = np.asarray([f["transform_matrix"] for f in meta["frames"]])[:, :3]
    np.testing.assert_allclose(np.asarray(got["camera_to_worlds"]), ours, atol=1e-6)
    assert np.abs(np.asarray(got["distortion"])).max() == 0


def test_nerfstudio_dataparser_reads_the_distortion(tmp_path: Path) -> None:
    run, frames = _run_with_distortion(tmp_path, (0.1, -0.05, 0.001, 0.002, 0.01))
    got = _nerfstudio_reads(export_nerfstudio(run, tmp_path / "ns", frames=frames).parent)
    # nerfstudio's order: k1, k2, k3, k4, p1, p2
    np.testing.assert_allclose(got["distortion"][0], [0.1, -0.05, 0.01, 0.0, 0.001, 0.002], atol=1e-7)


def _run_with_distortion(folder: Path, dist: tuple[float, ...]) -> tuple[Path, Path]:
    """A run folder (trajectory.txt only) and its input frames, a camera with ``dist``."""
    fake = FakeSequence(n=2, dist=dist)
    frames = write_tum_sequence(fake, folder / "frames")
    (folder / "run").mkdir()
    assert fake.ground_truth is not None
    write_tum_trajectory(folder / "run" / "trajectory.txt", fake.ground_truth)
    return folder / "run", frames


def test_nerfstudio_writes_distortion(tmp_path: Path) -> None:
    run, frames = _run_with_distortion(tmp_path, (0.1, -0.05, 0.001, 0.002, 0.01))
    meta = json.loads(export_nerfstudio(run, tmp_path / "ns", frames=frames).read_text())
    assert [meta[k] for k in ("k1", "k2", "p1", "p2", "k3")] == pytest.approx([0.1, -0.05, 0.001, 0.002, 0.01])
    assert "ply_file_path" not in meta


def test_colmap_reads_back_with_pycolmap(run_dir: Path, tmp_path: Path) -> None:
    pycolmap = pytest.importorskip("pycolmap")
    model = export_colmap(run_dir, tmp_path / "colmap")
    rec = pycolmap.Reconstruction(str(model))
    seq = load_run_keyframes(run_dir).sequence
    K = seq.intrinsics
    assert len(rec.cameras) == 1 and len(rec.images) == 3 and len(rec.points3D) == 0
    cam = rec.cameras[1]
    assert cam.model.name == "PINHOLE" and (cam.width, cam.height) == (K.width, K.height)
    np.testing.assert_allclose(cam.params, [K.fx, K.fy, K.cx + 0.5, K.cy + 0.5])
    gt = seq.ground_truth
    assert gt is not None
    by_name = {im.name: im for im in rec.images.values()}
    assert sorted(by_name) == [f"frame_{i:06d}.png" for i in KEYFRAMES]
    for i in KEYFRAMES:
        im = by_name[f"frame_{i:06d}.png"]
        cam_from_world = im.cam_from_world() if callable(im.cam_from_world) else im.cam_from_world
        np.testing.assert_allclose(cam_from_world.matrix(), invert_pose(gt.world_from_cam_F44[i])[:3], atol=1e-6)
        assert (tmp_path / "colmap" / "images" / im.name).is_file()


@pytest.mark.parametrize(
    "dist, model, params",
    [
        ((0.1, -0.05, 0.001, 0.002), "OPENCV", [0.1, -0.05, 0.001, 0.002]),
        ((0.1, -0.05, 0.001, 0.002, 0.01), "FULL_OPENCV", [0.1, -0.05, 0.001, 0.002, 0.01, 0.0, 0.0, 0.0]),
    ],
)
def test_colmap_distortion_models(tmp_path: Path, dist: tuple[float, ...], model: str, params: list[float]) -> None:
    pycolmap = pytest.importorskip("pycolmap")
    run, frames = _run_with_distortion(tmp_path, dist)
    cam = pycolmap.Reconstruction(str(export_colmap(run, tmp_path / "out", frames=frames))).cameras[1]
    assert cam.model.name == model
    np.testing.assert_allclose(cam.params[4:], params)


def test_errors(run_dir: Path, tmp_path: Path) -> None:
    (run_dir / "summary.json").write_text(json.dumps({"sequence": "elsewhere"}))
    with pytest.raises(InputError, match=r"does not hold its input frames .* pass the run's input with --frames PATH"):
        export_colmap(run_dir, tmp_path / "x")
    other = write_tum_sequence(FakeSequence(n=2), tmp_path / "other")  # keyframes 3 and 5 are not in it
    with pytest.raises(InputError, match=r"no frame in 'other' within 1 ms \(2 of 3 unmatched\): is it the run's input\?"):
        export_colmap(run_dir, tmp_path / "x", frames=other)
    with pytest.raises(InputError, match="trajectory.txt not found"):
        export_nerfstudio(tmp_path, tmp_path / "x")
    with pytest.raises(InputError, match="run folder not found"):
        export_nerfstudio(tmp_path / "none", tmp_path / "x")
