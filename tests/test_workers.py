"""The helper thread: deferred or aside, errors where the result is asked, safe across fork."""

from __future__ import annotations

import multiprocessing
import threading

import pytest

from swarm_cover_env.core import workers
from swarm_cover_env.core.workers import run_aside, set_threads, threads, use_threads


def test_one_thread_defers_the_work_to_the_result_in_the_calling_thread():
    calls: list[int] = []
    with use_threads(1):
        pending = run_aside(lambda: calls.append(threading.get_ident()) or 7)
        assert calls == []  # nothing ran yet: the step's order is unchanged
        assert pending.result() == 7
        assert pending.result() == 7  # once only
    assert calls == [threading.get_ident()]


def test_two_threads_run_the_work_on_another_thread():
    started = threading.Event()
    release = threading.Event()

    def work() -> int:
        started.set()
        assert release.wait(10)
        return threading.get_ident()

    with use_threads(2):
        pending = run_aside(work)
        assert started.wait(10)  # running before anyone asked for it
        release.set()
        assert pending.result() != threading.get_ident()


@pytest.mark.parametrize("count", [1, 2])
def test_the_work_s_error_is_raised_where_its_result_is_asked(count):
    def fail() -> None:
        raise FloatingPointError("state became non-finite")

    with use_threads(count):
        pending = run_aside(fail)
        with pytest.raises(FloatingPointError, match="non-finite"):
            pending.result()


def _child(queue) -> None:
    queue.put(run_aside(lambda: 41 + 1).result())


def test_a_forked_child_gets_its_own_helper_thread():
    with use_threads(2):
        assert run_aside(lambda: 1).result() == 1  # the parent's helper exists
        context = multiprocessing.get_context("fork")
        queue = context.Queue()
        child = context.Process(target=_child, args=(queue,))
        child.start()
        assert queue.get(timeout=30) == 42
        child.join(30)
        assert child.exitcode == 0


@pytest.mark.parametrize(
    ("value", "error", "match"),
    [
        (0, ValueError, "threads must be >= 1, got 0"),
        (1.5, TypeError, "int, got float"),
        (True, TypeError, "int, got bool"),
    ],
)
def test_bad_thread_counts_are_refused_and_nothing_changes(value, error, match):
    before = threads()
    with pytest.raises(error, match=match):
        set_threads(value)
    assert threads() == before


@pytest.mark.parametrize(("text", "expected"), [("", None), ("1", 1), (" 2 ", 2), ("4", 4)])
def test_the_environment_variable_sets_the_count(monkeypatch, text, expected):
    monkeypatch.setenv(workers.THREADS_ENV_VAR, text)
    if expected is None:
        expected = min(workers.MAX_THREADS, workers.available_cores())
    assert workers._from_environment() == expected


@pytest.mark.parametrize(("text", "match"), [("two", "positive integer, got 'two'"), ("0", ">= 1")])
def test_a_bad_environment_variable_is_named(monkeypatch, text, match):
    monkeypatch.setenv(workers.THREADS_ENV_VAR, text)
    with pytest.raises(ValueError, match=f"{workers.THREADS_ENV_VAR}.*{match}"):
        workers._from_environment()
