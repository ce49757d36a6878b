"""The application's one user-facing error, in a module that imports nothing.

:mod:`wavehil.app.cli` catches it without loading the flags (and with them numpy), so
``wavehil --help`` stays quick; :mod:`wavehil.app.flags` re-exports it for the subcommands.
"""


class CliError(Exception):
    """A user-facing error: printed as ``wavehil: error: …``, exit status 2."""
