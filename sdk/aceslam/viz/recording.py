"""Opening a Rerun recording: the lazy ``rerun`` import and the sinks (a spawned viewer, an ``.rrd`` file).

``rerun-sdk`` is the optional ``viz`` extra: nothing here imports it until a recording is asked
for, and its absence is an :class:`~aceslam.errors.InputError` that names the extra.
"""

from __future__ import annotations

import logging
import os
import shutil
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

from aceslam.errors import InputError

log = logging.getLogger(__name__)

APPLICATION_ID = "aceslam"
INSTALL_HINT = "pip install 'aceslam[viz]'"


def import_rerun() -> ModuleType:
    """The ``rerun`` module, or an :class:`InputError` saying how to install it."""
    try:
        import rerun
    except ImportError:
        raise InputError(f"the viewer needs rerun-sdk: {INSTALL_HINT}") from None
    return rerun


def _viewer_executable() -> str:
    """The ``rerun`` viewer binary: beside this interpreter (a venv's bin/) first, else on PATH."""
    beside = Path(sys.executable).with_name("rerun")
    found = str(beside) if beside.is_file() else shutil.which("rerun")
    if found is None:
        raise InputError(f"the Rerun viewer executable `rerun` is not installed: {INSTALL_HINT}")
    return found


def check_display() -> None:
    """A native viewer window needs a display; without one Rerun would only log a failure later."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise InputError(
            "the Rerun viewer needs a display (neither DISPLAY nor WAYLAND_DISPLAY is set): write a recording "
            "instead (--viz-save FILE.rrd; `aceslam view RUN_DIR --save FILE.rrd`) and open it with `rerun FILE.rrd`"
        )


def default_blueprint(rr: ModuleType, latency: bool = False, moving_mask: bool = False) -> Any:
    """The layout a recording opens with: the 3D world (trajectories, frusta, map points) beside
    λ / static share, the inlier count and the summary, and where the run has them (``latency``:
    real time; ``moving_mask``: the moving-content mask is on) the pose latency and the mask
    (entity paths: :mod:`aceslam.viz.logger`)."""
    rrb = rr.blueprint
    views = [
        rrb.TimeSeriesView(
            name="inlier ratio λ, static share",
            origin="metrics",
            contents=["metrics/inlier_ratio", "metrics/static_share"],
        ),
        rrb.TimeSeriesView(name="inliers", origin="metrics", contents=["metrics/inliers"]),
    ]
    if latency:
        views.append(rrb.TimeSeriesView(name="pose latency (ms)", origin="metrics", contents=["metrics/pose_latency_ms"]))
    if moving_mask:
        views.append(rrb.Spatial2DView(name="moving content", origin="moving_mask"))
    side = rrb.Vertical(*views, rrb.TextDocumentView(name="summary", origin="summary"))
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Spatial3DView(name="world", origin="world"), side, column_shares=[3, 1]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed"),
    )


def open_recording(
    recording_name: str, spawn: bool = False, save_path: Path | None = None, latency: bool = False, moving_mask: bool = False
) -> Any:
    """A ``rerun.RecordingStream`` named ``recording_name`` that streams to a spawned (or already
    running) viewer when ``spawn``, and/or writes ``save_path`` (an ``.rrd``). At least one is needed.
    ``latency`` / ``moving_mask``: the layout shows those views (see :func:`default_blueprint`)."""
    if not spawn and save_path is None:
        raise InputError("a recording needs a viewer (--viz) or a file (--viz-save FILE.rrd)")
    if spawn:
        check_display()
    rr = import_rerun()
    rec = rr.RecordingStream(APPLICATION_ID)
    rec.send_recording_name(recording_name)
    sinks = []
    if save_path is not None:
        save_path.parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(save_path)))
    if spawn:
        # connect=False: the sinks below decide where the data goes (a viewer already listening on
        # the port is reused, as rr.spawn does)
        rr.spawn(executable_path=_viewer_executable(), connect=False, recording=rec)
        sinks.append(rr.GrpcSink())
    rec.set_sinks(*sinks, default_blueprint=default_blueprint(rr, latency, moving_mask))
    log.info("Rerun recording %r: %s", recording_name, ", ".join(type(s).__name__ for s in sinks))
    return rec
