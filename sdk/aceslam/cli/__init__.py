"""The ``aceslam`` command line (see :mod:`aceslam.cli.app`)."""

from aceslam.cli.app import main

__all__ = ["main"]
