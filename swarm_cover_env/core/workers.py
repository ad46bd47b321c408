"""A helper thread for work that can overlap the rest of a step.

The compiled kernels release the GIL (numba's ``nogil``), so a kernel handed to another thread
runs on another core while the calling thread carries on with Python and numpy. The batched
env hands aside, in one compiled call, the neighbour pass (which the observation needs) and
then the Lloyd coverage search (which the reward needs); the calling thread meanwhile
computes the infos' reference actions and reads the sensing field, then joins each part for
the chunks the helper has not reached
(:class:`~swarm_cover_env.observations.SharedSearch`) and builds the observations. Results do
not depend on the thread count: the work handed aside is a pure function of its inputs, and
its caller waits for it before anything reads what it writes.

The count is chosen once per process from the environment variable ``SWARM_COVER_THREADS``
(a positive integer; by default 2, or 1 on a one-core machine); :func:`use_threads` changes it
in a ``with`` block and :func:`set_threads` for the rest of the process. With 1 thread, the
work handed aside runs in the calling thread when its result is first asked for (a step's
values are the same either way; only where the search runs changes).
"""

from __future__ import annotations

import os
import queue
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, Generic, TypeVar

__all__ = [
    "THREADS_ENV_VAR",
    "Pending",
    "available_cores",
    "run_aside",
    "set_threads",
    "threads",
    "use_threads",
]

THREADS_ENV_VAR = "SWARM_COVER_THREADS"
MAX_THREADS = 2  # the calling thread and one helper: a step's work aside runs in one queue

T = TypeVar("T")


def available_cores() -> int:
    """Cores this process may use (its CPU affinity; a pinned worker may have one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - platforms without affinity (macOS, Windows)
        return os.cpu_count() or 1


def _checked(value: Any, source: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"{source} must be an int, got {type(value).__name__}")
    if value < 1:
        raise ValueError(f"{source} must be >= 1, got {value}")
    return value


def _from_environment() -> int:
    text = os.environ.get(THREADS_ENV_VAR, "").strip()
    if not text:
        return min(MAX_THREADS, available_cores())
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"{THREADS_ENV_VAR} must be a positive integer, got {text!r}") from None
    return _checked(value, THREADS_ENV_VAR)


_threads = _from_environment()
_jobs: queue.SimpleQueue[_Job] | None = None  # the helper's inbox; None until first used
_lock = threading.Lock()


class _Job:
    """One piece of work for the helper: its call, and its outcome behind a held lock."""

    __slots__ = ("args", "done", "error", "value", "work")

    def __init__(self, work: Callable[..., Any], args: tuple[Any, ...]) -> None:
        self.work, self.args = work, args
        self.value: Any = None
        self.error: BaseException | None = None
        self.done = threading.Lock()
        self.done.acquire()  # released by the helper when the outcome is in

    def run(self) -> None:
        try:
            self.value = self.work(*self.args)
        except BaseException as exc:  # handed to the caller's thread, raised there
            self.error = exc
        finally:
            self.work = self.args = None  # type: ignore[assignment]
            self.done.release()

    def outcome(self) -> Any:
        with self.done:  # waits for the helper
            pass
        if self.error is not None:
            raise self.error
        return self.value


def _serve(jobs: queue.SimpleQueue[_Job]) -> None:
    while True:
        jobs.get().run()


def _inbox() -> queue.SimpleQueue[_Job]:
    # A lean hand-off (one queue put, one lock per job): a thread pool's submit costs tens of
    # microseconds a step, comparable to the small scenario's whole search.
    global _jobs
    with _lock:
        if _jobs is None:
            _jobs = queue.SimpleQueue()
            # daemon: a search nobody waits for must not hold the interpreter at exit
            threading.Thread(
                target=_serve, args=(_jobs,), name="swarm-cover-helper", daemon=True
            ).start()
        return _jobs


def _forget_helper() -> None:
    # A forked child inherits the inbox but not the thread serving it: handing it work would
    # wait forever, so the child starts its own helper on first use.
    global _jobs, _lock
    _jobs, _lock = None, threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_helper)


def threads() -> int:
    """The number of threads a step may use (1: everything in the calling thread)."""
    return _threads


def set_threads(count: int) -> None:
    """Use ``count`` threads from now on; counts above 2 act as 2 (one helper is all a step uses).

    Raises
    ------
    TypeError
        If ``count`` is not an int.
    ValueError
        If ``count`` < 1.
    """
    global _threads
    _threads = _checked(count, "threads")


@contextmanager
def use_threads(count: int) -> Iterator[int]:
    """Run a block with ``count`` threads (see :func:`set_threads`); restores the previous count."""
    previous = _threads
    set_threads(count)
    try:
        yield count
    finally:
        set_threads(previous)


class Pending(Generic[T]):
    """The result of work handed aside by :func:`run_aside`; :meth:`result` waits for it.

    ``fetch`` gives the value: a running future's ``result``, or the deferred work itself.
    """

    def __init__(self, fetch: Callable[[], T]) -> None:
        self._fetch: Callable[[], T] | None = fetch
        self._value: T | None = None

    def result(self) -> T:
        """The work's return value (its exception is raised here, in the caller's thread)."""
        if self._fetch is not None:
            self._value = self._fetch()
            self._fetch = None
        return self._value  # type: ignore[return-value]


def run_aside(work: Callable[..., T], *args: Any) -> Pending[T]:
    """Start ``work(*args)`` on the helper thread, or defer it to :meth:`Pending.result` with 1.

    ``work`` must not touch state that the caller changes before it asks for the result.
    """
    if _threads < 2:
        return Pending(lambda: work(*args))
    job = _Job(work, args)
    _inbox().put(job)
    return Pending(job.outcome)
