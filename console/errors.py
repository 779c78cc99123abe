"""Errors the command-line applications share (a module of its own so that the applications
do not import ``console.cli``, which imports them)."""


class CLIError(Exception):
    """Bad input on the command line: printed as one line, exit status 2."""
