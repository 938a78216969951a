"""Errors shared by the command line and the service shells."""


class CliError(Exception):
    """A user-facing error of the ``obik`` command: printed as one line, exit code 2."""
