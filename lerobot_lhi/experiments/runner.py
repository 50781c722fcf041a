"""The reproduction's step runner: commands as processes with their logs, steps scheduled side by side.

A step is a named function (``(name, fn)``) that reads what other steps wrote; ``needs[name]`` lists them (a step not
listed reads every step before it). Up to ``lanes`` steps run at once, each with cores / lanes torch threads, the
earliest ready step of the plan first. A command a step runs (``run``) gets its lane's threads, writes its output to
a log and is ended by ``stop`` (SIGTERM, then SIGKILL), so an interrupted run leaves no process behind.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from pathlib import Path
from typing import TypeVar

from lerobot_lhi.interrupts import exit_code, raise_on_sigterm

log = logging.getLogger(__name__)
T = TypeVar("T")


def resumable(prog: str, run: Callable[[], T], done: Path, what: str = "steps") -> T:
    """``run()``, stopped by Ctrl-C or SIGTERM alike (its runner ends its commands): then one line on what is done
    under ``done`` (the markers a rerun skips) and exit 130 / 143."""
    previous = raise_on_sigterm()
    try:
        return run()
    except KeyboardInterrupt as e:
        n = sum(1 for _ in done.iterdir()) if done.is_dir() else 0
        print(
            f"{prog}: interrupted; {n} {what} done under {done}. The same command goes on from there",
            file=sys.stderr,
        )
        sys.exit(exit_code(e))
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


class Runner:
    def __init__(self, lanes: int = 1, env: dict[str, str] | None = None):
        self.lanes = lanes
        self.env = env or {}  # set for every command it runs, over this process's environment
        self.lane = threading.local()  # the torch threads of the step this thread runs, inside a group
        self._procs: set[subprocess.Popen] = set()  # the commands running now (`stop` ends them)
        self._procs_lock = threading.Lock()
        self._stopping = False

    def run(self, step: str, cmd: list[str], log_path: Path) -> None:
        """Run one command, its output to ``log_path``; raise with the log's tail when it fails."""
        env = {
            **os.environ,
            "HF_HUB_OFFLINE": "1",
            "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
            **self.env,
        }
        if getattr(self.lane, "threads", None):
            env["OMP_NUM_THREADS"] = env["MKL_NUM_THREADS"] = str(self.lane.threads)
        with open(log_path, "w") as f:
            f.write(" ".join(cmd) + "\n\n")
            f.flush()
            with self._procs_lock:
                if self._stopping:
                    raise RuntimeError(f"step {step!r} not started: the run is being stopped")
                proc = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, env=env)
                self._procs.add(proc)
            try:
                rc = proc.wait()
            finally:
                with self._procs_lock:
                    self._procs.discard(proc)
        if rc:
            tail = "".join(log_path.read_text().splitlines(keepends=True)[-25:])
            raise RuntimeError(f"step {step!r} failed (exit {rc}); log {log_path}:\n{tail}")

    def stop(self, grace_s: float = 30.0) -> None:
        """End the commands in progress and start no more: SIGTERM (our recorder then keeps its finished episodes,
        lerobot-train its saved checkpoints, which the next run resumes from), SIGKILL after ``grace_s``. A terminal's
        Ctrl-C reaches them itself; a ``kill`` of this process alone would otherwise leave them running."""
        with self._procs_lock:
            self._stopping = True
            procs = list(self._procs)
        for proc in procs:
            proc.send_signal(signal.SIGTERM)
        deadline = time.time() + grace_s
        for proc in procs:
            try:
                proc.wait(max(0.0, deadline - time.time()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()

    def _in_lane(self, fn: Callable[[], None], threads: int | None) -> None:
        self.lane.threads = threads
        try:
            fn()
        finally:
            self.lane.threads = None

    def schedule(
        self,
        todo: list[tuple[str, Callable[[], None]]],
        needs: dict[str, tuple[str, ...]],
        on_finish: Callable[[list[str]], object] = print,
    ) -> None:
        """Run ``todo``: up to ``lanes`` steps at once, each with cores / lanes torch threads; a step starts when
        none of its ``needs`` (every step before it, if it has none listed) is still to run; the earliest such step
        in the plan goes first. After a failure nothing new starts, the running steps finish, and the first failure
        is raised. ``on_finish`` gets the steps still running whenever one ends."""
        lanes = self.lanes
        threads = max(1, (os.cpu_count() or 1) // lanes) if lanes > 1 else None
        order = [n for n, _ in todo]
        fns, pending, running = dict(todo), list(order), {}
        failure: BaseException | None = None

        def ready(name: str) -> bool:
            wait_for = needs.get(name, order[: order.index(name)])
            return not set(wait_for) & (set(pending) | set(running.values()))

        with ThreadPoolExecutor(lanes) as pool:
            try:
                while pending or running:
                    while (
                        failure is None
                        and len(running) < lanes
                        and (start := next(filter(ready, pending), None))
                    ):
                        pending.remove(start)
                        running[pool.submit(self._in_lane, fns[start], threads)] = start
                    if not running:
                        break  # a failure, or needs that never come (a bug in the plan): nothing else can start
                    finished, _ = wait(running, return_when=FIRST_COMPLETED)
                    for f in finished:
                        running.pop(f)
                        if f.exception() is not None and failure is None:
                            failure = f.exception()
                        on_finish(list(running.values()))
            except KeyboardInterrupt:
                self.stop()  # before the pool's exit waits for the running steps
                wait(running, timeout=5)  # the stopped commands' steps end at once
                # a step that runs in this process
                if busy := [n for f, n in running.items() if not f.done()]:
                    log.warning(
                        "stopping: waiting for %s to finish (it runs inside this process)", " + ".join(busy)
                    )
                raise
        if failure is not None:
            raise failure
        if pending:
            raise RuntimeError(f"steps {pending} wait for steps that are not in the plan")
