"""Subcommands of the ``flm`` command line (see :mod:`flm_tools.cli`)."""
