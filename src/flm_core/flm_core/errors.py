"""The exceptions of flm_ros, in one place (as python-control's ``exception.py`` and mcap's).

Importing this module has no side effects. Everything a user can fix is an :class:`FlmError`; the
``flm`` command prints it as one line and exits with code 2.

==========================  ===================================================================
exception                   raised when
==========================  ===================================================================
:class:`FlmError`           base class of the errors a user can fix
:class:`FlmParameterError`  a parameter name is unknown or its value outside its spec (also a
                            ``ValueError``, so numerical callers may catch that)
:class:`FlmUsageError`      a command was called wrongly, or one of its input files is unusable
:class:`BagError`           a bag cannot be read or written: missing, not MCAP, empty, corrupt
==========================  ===================================================================
"""

from __future__ import annotations

__all__ = ['BagError', 'FlmError', 'FlmParameterError', 'FlmUsageError', 'ReportedInterrupt']


class FlmError(Exception):
    """An error the user can fix: bad input, a bad file, a refused request (exit code 2)."""


class FlmParameterError(FlmError, ValueError):
    """A parameter name is unknown or its value is outside what the spec allows."""


class FlmUsageError(FlmError):
    """A mistake in how a command was called or in its input files (exit code 2)."""


class BagError(FlmUsageError):
    """A bag cannot be read: missing, unreadable, not MCAP, empty or corrupt (exit code 2)."""


class ReportedInterrupt(KeyboardInterrupt):
    """Ctrl-C or SIGTERM whose command has already said what it stopped and what it kept.

    The command line (:func:`flm_tools.cli.main`) then exits as interrupted without its own
    ``interrupted`` line, which would say it a second time.
    """
