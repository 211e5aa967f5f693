"""A group of coachd processes with their logs in a run folder, stopped in order.

Children run in their own sessions, so a Ctrl-C reaches only the
orchestrator, which then stops them in the reverse order of starting:
clients first, the daemon last (it ramps the robot down to standstill).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM when the orchestrator dies (Linux prctl)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def coachd_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "coachd.cli", *args]


def standalone_daemon(*args: str) -> list[str]:
    """``coachd daemon`` with no bus and no learner: the current policy again and again."""
    return coachd_command("daemon", "--mode", "repeat", "--no-bus", *args)


@dataclass
class Child:
    name: str
    process: subprocess.Popen[bytes]
    stdout: Path
    stderr: Path
    _files: list[IO[bytes]] = field(default_factory=list)

    @property
    def running(self) -> bool:
        return self.process.poll() is None

    def stop(self, timeout: float) -> int:
        if self.running:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                self.process.terminate()
                try:
                    self.process.wait(5)
                except subprocess.TimeoutExpired:
                    self.process.kill()
                    self.process.wait()
        for f in self._files:
            f.close()
        return int(self.process.returncode)


class ProcessGroup:
    def __init__(self, log_dir: Path, env: dict[str, str] | None = None):
        self.log_dir = log_dir
        self.env = {**os.environ, **(env or {})}
        self.children: list[Child] = []

    def start(self, name: str, argv: list[str]) -> Child:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        out, err = self.log_dir / f"{name}.out", self.log_dir / f"{name}.log"
        fo, fe = out.open("wb"), err.open("wb")
        proc = subprocess.Popen(
            argv,
            stdout=fo,
            stderr=fe,
            stdin=subprocess.DEVNULL,
            env=self.env,
            start_new_session=True,
            preexec_fn=_die_with_parent,
        )
        child = Child(name, proc, out, err, [fo, fe])
        self.children.append(child)
        return child

    def get(self, name: str) -> Child:
        return next(c for c in self.children if c.name == name)

    def stop_all(self, timeout: float = 10.0) -> dict[str, int]:
        codes = {}
        for child in reversed(self.children):
            codes[child.name] = child.stop(timeout)
        return codes
