"""Errors that mean bad input rather than a bug: the command lines report them in one line
on stderr and exit with status 2."""


class InputError(ValueError):
    """Bad input of any kind."""


class DataError(InputError):
    """Missing, malformed or mismatched data."""


class RunError(InputError):
    """A RUN directory that is not a finished checkpoint, or one of another config."""
