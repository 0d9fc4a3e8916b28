"""Tasks run in forked children give what they give in this process, in the order asked,
and a child that fails costs only time: its task runs again here."""

import os
import time

import pytest

import mpc_share._forked as forked
from mpc_share._forked import run_forked

needs_fork = pytest.mark.skipif(not hasattr(os, "fork") or (os.cpu_count() or 1) < 2,
                                reason="no fork or a single CPU")


@pytest.fixture(autouse=True)
def _alone(monkeypatch):
    """Threads other tests left behind (a pool's) would make run_forked go serial; the
    tasks here take no lock, so fork as if this thread were alone."""
    monkeypatch.setattr(forked.threading, "active_count", lambda: 1)


@needs_fork
def test_the_processes_share_the_tasks_and_return_them_in_the_order_asked(tmp_path):
    parent = os.getpid()

    def meeting(name: str, other: str) -> bytes:
        """Says where it ran, once the other task has started too: run one after another
        in one process, the first would wait (30 s, then go on) for a task not begun."""
        (tmp_path / name).touch()
        deadline = time.monotonic() + 30.0
        while not (tmp_path / other).exists() and time.monotonic() < deadline:
            time.sleep(0.005)
        return f"{name}:{os.getpid() != parent}:{(tmp_path / other).exists()}".encode()

    out = run_forked({"a": lambda: meeting("a", "b"), "b": lambda: meeting("b", "a")})
    assert list(out) == ["a", "b"]
    # Both met the other running: one ran here, the other in a child.
    assert sorted(out.values()) == sorted([b"a:False:True", b"b:True:True"]) or \
        sorted(out.values()) == sorted([b"a:True:True", b"b:False:True"])


@needs_fork
def test_no_more_processes_than_cpus(monkeypatch):
    forks = []
    original = forked._fork
    monkeypatch.setattr(forked, "_fork", lambda task: forks.append(1) or original(task))
    tasks = {f"t{k}": (lambda k=k: f"{k}:{os.getpid()}".encode()) for k in range(12)}
    out = run_forked(tasks)
    assert [v.split(b":")[0] for v in out.values()] == [str(k).encode() for k in range(12)]
    assert len(forks) == min(12, os.cpu_count()) - 1
    assert len({v.split(b":")[1] for v in out.values()}) <= os.cpu_count()


def test_too_many_tasks_are_refused():
    with pytest.raises(ValueError, match="at most"):
        run_forked({f"t{k}": (lambda: b"") for k in range(forked.MAX_TASKS + 1)})


@needs_fork
def test_a_failing_child_is_run_again_here():
    parent = os.getpid()

    def only_here() -> bytes:
        if os.getpid() != parent:
            raise RuntimeError("fails in the child")
        return b"done here"

    out = run_forked({"first": lambda: b"x" * 200_000, "second": only_here})
    assert out == {"first": b"x" * 200_000, "second": b"done here"}


@needs_fork
def test_large_results_pass_through_the_pipe():
    big = bytes(range(256)) * 4096  # 1 MiB: larger than a pipe's buffer
    assert run_forked({"here": lambda: b"", "child": lambda: big})["child"] == big


def test_the_parents_error_propagates_and_no_child_is_left(monkeypatch):
    pids = []
    original = forked._fork

    def recording(task):
        pid, fd = original(task)
        pids.append(pid)
        return pid, fd

    monkeypatch.setattr(forked, "_fork", recording)

    def boom() -> bytes:
        raise ValueError("the parent's task failed")

    with pytest.raises(ValueError, match="parent's task"):
        run_forked({"here": boom, "child": lambda: b"fine"})
    assert len(pids) == (1 if forked.can_fork() else 0)
    for pid in pids:
        with pytest.raises(ChildProcessError):
            os.waitpid(pid, os.WNOHANG)  # already reaped: no zombie left


def test_without_fork_the_tasks_run_one_after_another(monkeypatch):
    monkeypatch.setattr(forked, "can_fork", lambda: False)
    parent = os.getpid()
    out = run_forked({"a": lambda: str(os.getpid() == parent).encode(),
                      "b": lambda: str(os.getpid() == parent).encode()})
    assert out == {"a": b"True", "b": b"True"}


@pytest.mark.slow
def test_identification_plots_are_the_same_drawn_in_parallel(monkeypatch, varying_log):
    from mpc_share.identification import identify
    from mpc_share.identification._report import render_plots

    result = identify(varying_log, ident_range=(0.0, 30.0), valid_range=(30.0, 59.9),
                      fix={"T_N": 0.14})
    parallel = render_plots(result)
    monkeypatch.setattr(forked, "can_fork", lambda: False)
    serial = render_plots(result)
    assert set(parallel) == {"fit", "residuals"}
    assert parallel == serial


def test_another_python_thread_keeps_the_tasks_here(monkeypatch):
    monkeypatch.setattr(forked.threading, "active_count", lambda: 2)
    assert not forked.can_fork()
    parent = os.getpid()
    out = run_forked({"a": lambda: b"", "b": lambda: str(os.getpid() == parent).encode()})
    assert out["b"] == b"True"


@needs_fork
def test_a_started_task_runs_in_a_child_while_this_process_goes_on():
    parent = os.getpid()
    started = forked.start_forked(lambda: str(os.getpid() != parent).encode())
    assert sum(range(1000)) == 499500  # work here meanwhile
    assert started.result() == b"True"


@needs_fork
def test_a_started_task_that_fails_in_its_child_runs_here():
    parent = os.getpid()

    def only_here() -> bytes:
        if os.getpid() != parent:
            raise RuntimeError("fails in the child")
        return b"done here"

    assert forked.start_forked(only_here).result() == b"done here"


@needs_fork
def test_a_cancelled_task_leaves_no_child():
    import time

    started = forked.start_forked(lambda: time.sleep(30) or b"late")
    pid = started._child[0]
    started.cancel()
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)  # reaped: no such child any more
    started.cancel()  # a second cancel is harmless


def test_without_fork_a_started_task_runs_when_asked(monkeypatch):
    monkeypatch.setattr(forked, "can_fork", lambda: False)
    ran = []
    started = forked.start_forked(lambda: ran.append(1) or b"here")
    assert ran == []  # not yet
    assert started.result() == b"here" and ran == [1]


@needs_fork
def test_a_prepared_child_gets_ready_first_then_serves_the_request(tmp_path):
    parent = os.getpid()
    ready = tmp_path / "ready"

    def prepare() -> None:
        ready.write_text(str(os.getpid()))

    def serve(request: bytes) -> bytes:
        return request.upper() + (b"!" if os.getpid() != parent else b"?")

    server = forked.Prepared(prepare, serve)
    big = b"x" * 300_000  # larger than a pipe's buffer, both ways
    server.send(big)
    assert sum(range(1000)) == 499500  # work here meanwhile
    assert server.receive() == big.upper() + b"!"
    assert int(ready.read_text()) != parent  # prepared in the child
    server.cancel()  # nothing left to end


@needs_fork
def test_a_prepared_child_that_fails_is_served_here():
    parent = os.getpid()

    def serve(request: bytes) -> bytes:
        if os.getpid() != parent:
            raise RuntimeError("fails in the child")
        return b"here:" + request

    server = forked.Prepared(lambda: None, serve)
    assert server.request(b"abc") == b"here:abc"


def test_without_fork_a_prepared_request_is_served_here(monkeypatch):
    monkeypatch.setattr(forked, "can_fork", lambda: False)
    prepared = []
    server = forked.Prepared(lambda: prepared.append(1), lambda r: r[::-1])
    assert server.request(b"abc") == b"cba"
    assert prepared == []  # nothing to prepare for: it runs at the request


@needs_fork
def test_a_cancelled_prepared_child_is_ended_and_reaped():
    server = forked.Prepared(lambda: None, lambda r: r)
    pid = server._child[0]
    server.cancel()
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)  # already reaped: no zombie left
    sent = forked.Prepared(lambda: None, lambda r: r)
    sent.send(b"abc")
    pid = sent._child[0]
    sent.cancel()  # a request sent but never collected
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)


def test_a_request_is_sent_once_and_received_once(monkeypatch):
    monkeypatch.setattr(forked, "can_fork", lambda: False)
    server = forked.Prepared(lambda: None, lambda r: r)
    with pytest.raises(RuntimeError, match="no request was sent"):
        server.receive()
    server.send(b"a")
    with pytest.raises(RuntimeError, match="already sent"):
        server.send(b"b")
    assert server.receive() == b"a"
