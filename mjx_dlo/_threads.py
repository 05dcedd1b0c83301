"""One job on a host thread of its own, for work that overlaps the device's (compiles, builds)."""

from __future__ import annotations

import concurrent.futures
from collections.abc import Callable


def on_a_thread(job: Callable[[], object], name: str = "") -> concurrent.futures.Future:
    """`job()` started on a new host thread; its Future. The thread ends with the job."""
    pool = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix=name)
    try:
        return pool.submit(job)
    finally:
        pool.shutdown(wait=False)
