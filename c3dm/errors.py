"""Errors every command shares."""


class UsageError(Exception):
    """A bad argument: printed as one line, exit status 2, never a traceback."""
