"""The one spawner: own process group, SIGTERM when the parent dies, SIGINT -> TERM -> KILL."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

from servo_ros.ros.spawn import group_alive, spawn, stop_groups

PY = sys.executable


def _wait_gone(pid: int, timeout: float = 30.0) -> bool:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if not group_alive(pid):
            return True
        time.sleep(0.05)
    return False


def test_a_process_that_stops_on_sigint_exits_cleanly() -> None:
    code = 'import time\ntry:\n    time.sleep(60)\nexcept KeyboardInterrupt:\n    print("bye")\n'
    p = spawn([PY, '-c', code], os.environ)
    time.sleep(0.5)  # past the interpreter's start, inside the sleep
    assert os.getpgid(p.pid) == p.pid  # its own group
    assert stop_groups([p], grace=30.0) == [0]
    assert p.stdout is not None and p.stdout.read() == b'bye\n'
    assert not group_alive(p.pid)


def test_sigint_ignored_escalates_to_sigterm() -> None:
    code = 'import signal, time\nsignal.signal(signal.SIGINT, signal.SIG_IGN)\ntime.sleep(60)\n'
    p = spawn([PY, '-c', code], os.environ)
    time.sleep(0.5)
    assert stop_groups([p], grace=0.5) == [-signal.SIGTERM]


def test_the_child_gets_sigterm_when_its_parent_dies() -> None:
    parent = (
        'import os, sys, time\n'
        'from servo_ros.ros.spawn import spawn\n'
        "c = spawn([sys.executable, '-c', 'import time; time.sleep(120)'], os.environ)\n"
        'print(c.pid, flush=True)\n'
        'time.sleep(120)\n'
    )
    p = subprocess.Popen([PY, '-c', parent], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout is not None
        child = int(p.stdout.readline())
        assert group_alive(child)
        p.kill()  # no cleanup of its own: only the kernel's PR_SET_PDEATHSIG is left
        p.wait()
        assert _wait_gone(child), 'the orphan lives on'
    finally:
        if p.poll() is None:
            p.kill()
