"""Errors that mean bad input rather than a bug: the command lines report them, and a device
running out of memory, in one line on stderr and exit with status 2 (`report`)."""

import re
import sys


class InputError(ValueError):
    """Bad input of any kind."""


class DataError(InputError):
    """Missing, malformed or mismatched data."""


class RunError(InputError):
    """A RUN directory that is not a finished checkpoint, or one of another config."""


_OUT_OF_MEMORY = re.compile(r"RESOURCE_EXHAUSTED[^\n\[]*|Failed to allocate \d+ bytes on device '[^']*'|out of memory",
                            re.IGNORECASE)
"""How a device running out of memory reads: XLA's own allocations fail with RESOURCE_EXHAUSTED;
MuJoCo Warp's, made outside JAX's pool inside its FFI call, reach JAX as an UNKNOWN FFI error
that quotes Warp's "Failed to allocate N bytes on device 'cuda:0'" (one H100, 49,152 envs)."""


def report(e: Exception) -> int:
    """Print `e` as one `error:` line on stderr and return the exit status, 2. `e` is bad input
    or a RuntimeError; a RuntimeError counts as bad input only when it is the device running out
    of memory (the batch the command line asked for is too big for it), and any other is a bug,
    raised again with its traceback."""
    message = str(e)
    if isinstance(e, RuntimeError):
        found = _OUT_OF_MEMORY.search(message)
        if found is None:
            raise e
        message = (f"out of device memory ({found.group(0).strip()}): the batch does not fit beside what "
                   "is allocated: use fewer --envs, or XLA_PYTHON_CLIENT_PREALLOCATE=false (MuJoCo Warp "
                   "allocates outside JAX's pool, which takes 75 % of a GPU at start unless told to grow as "
                   "needed)")
    print(f"error: {message}", file=sys.stderr)
    return 2
