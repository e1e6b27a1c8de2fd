"""Helpers of the tests with the real ``ros2`` tools: commands, streams, loops, domains."""

from __future__ import annotations

import contextlib
import functools
import os
import shutil
import signal
import subprocess
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import IO, Any, TypeVar

from servo_ros.ros.domain import allocate_domain
from servo_ros.ros.spawn import group_alive

TAG_VAR = 'SERVO_ROS_TEST_TAG'
"""Environment variable with a per-environment value: finds every process left behind."""

T = TypeVar('T')


UNTIL_STOPPED = 1e6
"""[s] The ``duration`` of a loop that a test stops itself (Ctrl-C), the longest the schema
allows: simulated seconds in lockstep (about 3 days of wall time at the loop's best speed),
wall seconds in real time.  A module's loop must outlive the module: 600 s of lockstep took
590 s of wall time at 1000 steps/s under two ``yes``, less than test_cli_graph's queries, and
the later ones found no loop."""

DISCOVERY_MISSES = (
    'Node not found',
    'Wait for service timed out waiting for parameter services',
)
"""What ``ros2 param`` prints when it did not discover the node in its fixed time."""


PARAM_TRY_S = 60.0
"""[s] How long one ``ros2 param`` call may run before it is stopped and made again.

Its own waits end in 20 s (``--timeout``) plus 5 s (the parameter services), and the answer
takes about 2 s; but the service call itself has no time limit (ros2/ros2cli#1159), so a
response that never arrives leaves the command waiting forever, silent: seen once, under a
load average of 9, with a node that answered the same call from other clients.  Which side
lost it was not found; a response written before the CLI's new participant has matched its
response reader is one known way (slow discovery on a loaded machine)."""


class ToolTimeoutError(AssertionError):
    """A command did not end within its time limit (it was stopped)."""


def tail(text: str, lines: int = 40) -> str:
    """The last ``lines`` lines of ``text``."""
    return '\n'.join(text.strip().splitlines()[-lines:])


class Ros2:
    """``ros2`` commands in one test's environment (own domain, localhost discovery).

    Parameters
    ----------
    env : dict
        The sourced environment with ``ROS_DOMAIN_ID`` and the test's tag.
    workspace : Path
        The colcon workspace (``install/servo_ros/share/servo_ros`` has the config).
    logs : Path
        Where the output of long-running processes goes.
    """

    def __init__(self, env: dict[str, str], workspace: Path, logs: Path) -> None:
        self.env = env
        self.workspace = workspace
        self.share = workspace / 'install' / 'servo_ros' / 'share' / 'servo_ros'
        self.logs = logs
        self.domain_id = int(env['ROS_DOMAIN_ID'])
        exe = shutil.which('ros2', path=env['PATH'])
        assert exe is not None, 'ros2 is not on the sourced PATH'
        self.exe = exe
        self.loops: list[Loop] = []

    def run(
        self, *args: str, timeout: float = 90.0, check: bool = True
    ) -> subprocess.CompletedProcess[str]:
        """Run ``ros2 ARGS`` to its end; output captured (text).

        Raises AssertionError (with the output so far) when it does not end within
        ``timeout`` seconds, and, with ``check``, when it exits non-zero.
        """
        return self.tool(self.exe, *args, timeout=timeout, check=check)

    def param(
        self, verb: str, node: str, *args: str, timeout: float = 180.0
    ) -> subprocess.CompletedProcess[str]:
        """``ros2 param VERB NODE ARGS`` once the node and its parameter services are found.

        ``ros2 param`` first looks the node up in the daemon's graph (``--timeout``, its own
        option, 1 s by default: "Node not found"), then a new participant of its own waits a
        fixed 5 s for the node's parameter services ("Wait for service timed out").  On a
        machine whose cores are busy (the suite under load) that discovery can take longer;
        each of those two answers is retried until ``timeout``, and so is a call that hangs
        past :data:`PARAM_TRY_S` (a lost service response); any other outcome is final (an
        exit status other than 0 fails, with the output).
        """
        wait = ['--timeout', '20'] if verb != 'list' else []  # list has no --timeout
        t_end = time.monotonic() + timeout
        while True:
            try:
                res = self.run('param', verb, node, *args, *wait, check=False, timeout=PARAM_TRY_S)
            except ToolTimeoutError:
                if time.monotonic() + PARAM_TRY_S > t_end:
                    raise
                continue
            text = res.stdout + res.stderr
            missed = res.returncode != 0 and any(m in text for m in DISCOVERY_MISSES)
            if not missed or time.monotonic() > t_end:
                break
        if res.returncode != 0:
            msg = f'`ros2 param {verb} {node} {" ".join(args)}` exited {res.returncode}:\n{text}'
            raise AssertionError(msg)
        return res

    def tool(
        self, name: str, *args: str, timeout: float = 90.0, check: bool = True
    ) -> subprocess.CompletedProcess[str]:
        """Run the command ``name`` (``launch_test``, ``colcon``: from the sourced PATH)."""
        exe = shutil.which(name, path=self.env['PATH'])
        assert exe is not None, f'{name} is not on the sourced PATH'
        argv = [exe, *args]
        name = Path(exe).name
        proc = subprocess.Popen(
            argv,
            env=self.env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            stdin=subprocess.DEVNULL,
            text=True,
            start_new_session=True,
        )
        try:
            out, err = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            _stop_group(proc, grace=5.0)
            out, err = proc.communicate()
            msg = f'`{name} {" ".join(args)}` did not end within {timeout:g} s:\n{out}{err}'
            raise ToolTimeoutError(msg) from None
        res = subprocess.CompletedProcess(argv, proc.returncode, out, err)
        if check and res.returncode != 0:
            msg = f'`{name} {" ".join(args)}` exited {res.returncode}:\n{out}{err}'
            raise AssertionError(msg)
        return res

    def stream(self, *args: str, fifo: int | None = None) -> Stream:
        """Start ``ros2 ARGS`` (runs until stopped) and collect its output as it comes.

        ``fifo``: run it with ``chrt -f FIFO`` (real-time scheduling) where the system allows
        it, so that a measuring tool is not starved by the other load of a shared machine.
        """
        prefix = ['chrt', '-f', str(fifo)] if fifo is not None and fifo_allowed(fifo) else []
        return Stream([*prefix, self.exe, *args], self.env)

    def wait_for(
        self,
        probe: Callable[[], T | None],
        what: str,
        timeout: float = 120.0,
        alive: Callable[[], None] | None = None,
    ) -> T:
        """Call ``probe`` until it returns something other than None (or fail after timeout)."""
        t_end = time.monotonic() + timeout
        while True:
            if alive is not None:
                alive()
            got = probe()
            if got is not None:
                return got
            if time.monotonic() > t_end:
                msg = f'timed out after {timeout:g} s waiting for {what}'
                raise AssertionError(msg)
            time.sleep(0.2)  # polling interval of a condition, not a delay

    def nodes(self) -> list[str]:
        """``ros2 node list`` (one attempt)."""
        res = self.run('node', 'list', check=False)
        return res.stdout.split() if res.returncode == 0 else []

    def wait_nodes(self, names: Sequence[str], timeout: float = 120.0, **kw: Any) -> list[str]:
        """Wait until ``ros2 node list`` shows every node of ``names`` (full names)."""
        want = set(names)
        return self.wait_for(
            lambda: (lambda got: got if want <= set(got) else None)(self.nodes()),
            f'ros2 node list to show {sorted(want)}',
            timeout,
            **kw,
        )

    # -- loops ---------------------------------------------------------------------------
    def launch(
        self, *launch_args: str, name: str = 'launch', env: dict[str, str] | None = None
    ) -> Loop:
        """``ros2 launch servo_ros servo_loop.launch.py ARGS`` in its own process group."""
        argv = [self.exe, 'launch', 'servo_ros', 'servo_loop.launch.py', *launch_args]
        loop = Loop(self, [argv], self.logs / f'{name}.log', env)
        self.loops.append(loop)
        return loop

    def run_loop(
        self,
        scenario: str = 'large_step',
        *,
        mode: str = 'lockstep',
        duration: float = UNTIL_STOPPED,
        nodes: Sequence[str] = ('monitor', 'controller', 'reference', 'plant'),
        extra: Sequence[str] = (),
        name: str = 'run',
        env: dict[str, str] | None = None,
    ) -> Loop:
        """The loop as ``ros2 run servo_ros <node> --ros-args --params-file ...``, one per node.

        Every process is in one process group (Ctrl-C in a shell that started them in the
        background with job control off would reach all of them the same way).
        """
        cfg = self.share / 'config'
        common = [
            '--ros-args',
            '--params-file',
            str(cfg / 'servo_loop.yaml'),
            '--params-file',
            str(cfg / 'scenarios' / f'{scenario}.yaml'),
            '-p',
            f'mode:={mode}',
            '-p',
            f'duration:={float(duration)!r}',
            *extra,
        ]
        argvs = []
        for n in nodes:
            sim = ['-p', 'use_sim_time:=true'] if mode == 'lockstep' and n != 'plant' else []
            argvs.append([self.exe, 'run', 'servo_ros', n, *common, *sim])
        loop = Loop(self, argvs, self.logs / f'{name}.log', env)
        self.loops.append(loop)
        return loop

    def processes(self) -> list[tuple[int, str]]:
        """Live processes (pid, command line) that carry this test's tag."""
        tag = f'{TAG_VAR}={self.env[TAG_VAR]}'.encode()
        out = []
        for d in Path('/proc').iterdir():
            if not d.name.isdigit() or int(d.name) == os.getpid():
                continue
            try:
                environ = (d / 'environ').read_bytes()
                if tag not in environ.split(b'\0'):
                    continue
                stat = (d / 'stat').read_text()
                cmd = (d / 'cmdline').read_bytes().replace(b'\0', b' ').decode().strip()
            except OSError:
                continue
            if stat[stat.rindex(')') + 2] != 'Z':
                out.append((int(d.name), cmd))
        return out


@functools.cache
def fifo_allowed(priority: int) -> bool:
    """Whether ``chrt -f PRIORITY`` works here (root or CAP_SYS_NICE, and chrt installed)."""
    if shutil.which('chrt') is None:
        return False
    res = subprocess.run(['chrt', '-f', str(priority), 'true'], capture_output=True, timeout=30)
    return res.returncode == 0


def _stop_group(proc: subprocess.Popen[Any], grace: float = 30.0) -> int:
    """SIGINT to the process group of ``proc``, SIGKILL after ``grace`` s; its exit status."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGINT)
    try:
        return proc.wait(timeout=grace)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        raise


class Stream:
    """A long-running command whose merged output is read line by line in a thread."""

    def __init__(self, argv: list[str], env: dict[str, str]) -> None:
        self.argv = argv
        self.proc = subprocess.Popen(
            argv,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            text=True,
            bufsize=1,
            start_new_session=True,
        )
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._cond:
                self.lines.append(line.rstrip('\n'))
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    @property
    def text(self) -> str:
        with self._cond:
            return '\n'.join(self.lines)

    def wait_until(self, pred: Callable[[list[str]], bool], what: str, timeout: float) -> None:
        """Block until ``pred(lines)`` holds (fails if the command ends first, or on timeout)."""
        t_end = time.monotonic() + timeout
        with self._cond:
            while not pred(self.lines):
                left = t_end - time.monotonic()
                if left <= 0 or (self.proc.poll() is not None and not self._reader.is_alive()):
                    cmd = ' '.join(self.argv[1:])
                    state = 'timed out' if left <= 0 else f'exited {self.proc.returncode}'
                    last = tail('\n'.join(self.lines))
                    msg = f'`{cmd}` {state} waiting for {what}:\n{last}'
                    raise AssertionError(msg)
                self._cond.wait(timeout=min(left, 1.0))

    def stop(self, grace: float = 20.0) -> int:
        """SIGINT (Ctrl-C) to its process group; its exit status."""
        rc = self.proc.returncode
        if rc is None:
            rc = _stop_group(self.proc, grace)
        self._reader.join(timeout=10)
        return rc


class Loop:
    """Loop processes started by ``ros2 launch`` or ``ros2 run``, all in one process group.

    Parameters
    ----------
    ros : Ros2
        The test's environment.
    argvs : list of argv
        The commands (the first leads the process group).
    log : Path
        Merged output of every command.
    """

    def __init__(
        self, ros: Ros2, argvs: list[list[str]], log: Path, env: dict[str, str] | None = None
    ) -> None:
        self.ros = ros
        self.log = log
        self._fh: IO[bytes] = log.open('wb')
        self.procs: list[subprocess.Popen[bytes]] = []
        try:
            for argv in argvs:
                # one new process group (in this session, so that the others can join it)
                group = self.procs[0].pid if self.procs else 0
                self.procs.append(
                    subprocess.Popen(
                        argv,
                        env={**ros.env, **(env or {})},
                        stdout=self._fh,
                        stderr=subprocess.STDOUT,
                        stdin=subprocess.DEVNULL,
                        process_group=group,
                    )
                )
        except BaseException:
            for p in self.procs:
                p.kill()
                p.wait()
            raise
        self.pgid = self.procs[0].pid
        self.exit_codes: list[int] | None = None

    def output(self) -> str:
        """Everything the processes wrote so far (and after :meth:`stop`, all of it)."""
        if not self._fh.closed:
            self._fh.flush()
        return self.log.read_text(errors='replace')

    def check_alive(self) -> None:
        """Fail (with the log) if a process of the loop has ended."""
        for p in self.procs:
            if p.poll() is not None:
                cmd = ' '.join(str(a) for a in p.args[1:5])  # type: ignore[index]
                msg = f'`{cmd} ...` ended early ({p.returncode}):\n{tail(self.output())}'
                raise AssertionError(msg)

    def wait_running(self, topic: str = '/turntable/joint_states', timeout: float = 180.0) -> str:
        """Wait until a sample on ``topic`` is seen by ``ros2 topic echo --once``; the sample."""

        def probe() -> str | None:
            res = self.ros.run(
                'topic', 'echo', '--once', '--timeout', '20', topic, timeout=90.0, check=False
            )
            return res.stdout if res.returncode == 0 and 'header' in res.stdout else None

        return self.ros.wait_for(probe, f'a sample on {topic}', timeout, alive=self.check_alive)

    def stop(self, grace: float = 30.0) -> list[int]:
        """Ctrl-C: SIGINT to the process group, then wait; exit codes.  No process may remain."""
        if self.exit_codes is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.pgid, signal.SIGINT)
            t_end = time.monotonic() + grace
            killed = False
            while group_alive(self.pgid) or any(p.poll() is None for p in self.procs):
                if time.monotonic() > t_end:
                    with contextlib.suppress(ProcessLookupError):
                        os.killpg(self.pgid, signal.SIGKILL)
                    killed = True
                    t_end = time.monotonic() + 10
                time.sleep(0.05)  # polling the process table
            self.exit_codes = [p.wait() for p in self.procs]
            self._fh.close()
            assert not killed, f'loop still running {grace:g} s after SIGINT:\n{self.output()}'
        return self.exit_codes


@contextlib.contextmanager
def open_ros2(base_env: dict[str, str], workspace: Path, tmp: Path) -> Iterator[Ros2]:
    """A :class:`Ros2` with a fresh domain; at the end its loops and the ros2 daemon stop.

    Fails if any process started with this environment (the tag) is still alive then.
    """
    did, lock = allocate_domain()
    env = dict(base_env)
    env.update(
        ROS_DOMAIN_ID=str(did),
        ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
        ROS_LOG_DIR=str(tmp / 'ros_log'),
        PYTHONUNBUFFERED='1',
        RCUTILS_COLORIZED_OUTPUT='0',
    )
    env[TAG_VAR] = uuid.uuid4().hex
    logs = tmp / 'logs'
    logs.mkdir(parents=True, exist_ok=True)
    ros = Ros2(env, workspace, logs)
    try:
        yield ros
    finally:
        try:
            for loop in ros.loops:
                loop.stop()
            ros.run('daemon', 'stop', timeout=60.0, check=False)
            t_end = time.monotonic() + 30.0  # the daemon exits a moment after `daemon stop`
            while (left := ros.processes()) and time.monotonic() < t_end:
                time.sleep(0.1)  # polling the process table
            for pid, _ in left:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
            assert not left, f'processes left behind: {left}'
        finally:
            lock.close()


LOOP_NODES = ('monitor', 'controller', 'reference', 'plant')
"""The loop's nodes, in the order ``ros2 run`` starts them (the monitor first: c* takes ~2 s)."""
LOOP_STYLE = 'launch'
"""How :func:`start_loop` starts a loop: ``'launch'`` (``ros2 launch``) or ``'run'``."""


def start_loop(
    ros: Ros2,
    scenario: str = 'large_step',
    *,
    mode: str = 'lockstep',
    duration: float = UNTIL_STOPPED,
    namespace: str = '',
    rt_priority: int | None = None,
    style: str | None = None,
    name: str = 'loop',
) -> Loop:
    """Start the loop as a ROS user does, and wait until the table states flow.

    ``duration`` is :data:`UNTIL_STOPPED` by default, so that the loop runs while the tests
    query it, however slow the machine; the test stops it with Ctrl-C (:meth:`Loop.stop`).
    ``namespace`` (e.g. ``table1``) moves the whole loop.  ``rt_priority``: real time with
    ``SERVO_ROS_RT_PRIORITY`` (``SCHED_FIFO`` for plant, controller and reference), where
    the system allows it.
    """
    style = style or LOOP_STYLE
    ns = namespace.strip('/')
    env = {}
    if rt_priority is not None and fifo_allowed(rt_priority):
        env['SERVO_ROS_RT_PRIORITY'] = str(rt_priority)
    if style == 'launch':
        args = [f'scenario:={scenario}', f'mode:={mode}', f'duration:={float(duration)!r}']
        loop = ros.launch(*args, *([f'namespace:={ns}'] if ns else []), name=name, env=env)
    else:
        extra = ['-r', f'__ns:=/{ns}'] if ns else []
        loop = ros.run_loop(
            scenario,
            mode=mode,
            duration=duration,
            nodes=LOOP_NODES,
            extra=extra,
            name=name,
            env=env,
        )
    loop.wait_running(f'/{ns}/turntable/joint_states' if ns else '/turntable/joint_states')
    return loop
