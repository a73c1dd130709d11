"""The errors of flm_bringup (importing this module has no side effects)."""

from __future__ import annotations

from flm_core.errors import FlmUsageError

__all__ = ['RunError']


class RunError(FlmUsageError):
    """A run could not be started or did not finish (one line, exit code 2)."""
