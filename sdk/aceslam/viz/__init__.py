"""The Rerun viewer (optional extra ``viz``): :mod:`~aceslam.viz.logger` logs a run live,
:mod:`~aceslam.viz.run_outputs` replays a finished run's folder, :mod:`~aceslam.viz.recording`
opens the recording (``rerun-sdk`` is imported only then). Entity paths: ``docs/viewer.md``.
"""
