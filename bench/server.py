"""The real service as a child process on loopback (``python -m service`` under Granian), for the
HTTP benchmark and the reliability tests: start, wait for /ready, read its memory, stop it."""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

from service.settings import REPO_ROOT


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def resident_kib(pid: int) -> int:
    """VmRSS of a process in KiB, from /proc/PID/status."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise ValueError(f"no VmRSS line for process {pid}")


def cpu_and_faults(pid: int) -> tuple[float, int]:
    """The CPU seconds (user + system) a process has used and the minor page faults it has taken,
    from /proc/PID/stat (fields 14-15 and 10)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK"), int(fields[7])


class ServerProcess:
    """``with ServerProcess(model) as server: httpx.get(server.url + "/ready")``.

    ``env`` adds service settings (CFFGN_THREADS, CFFGN_WORKERS, ...); the output of the process
    goes to ``log`` (a file path) so that a failed start can say why.
    """

    def __init__(self, model: Path, log: Path, env: dict[str, str] | None = None, python: str = sys.executable):
        self.model = Path(model)
        self.log = Path(log)
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.env = {**os.environ, "CFFGN_MODEL": str(self.model), "HOST": "127.0.0.1", "PORT": str(self.port),
                    **(env or {})}
        self.python = python
        self.process: subprocess.Popen | None = None

    @property
    def pid(self) -> int:
        return self.process.pid

    def start(self) -> subprocess.Popen:
        """Start the process without waiting for it to be ready."""
        self.log.parent.mkdir(parents=True, exist_ok=True)
        with self.log.open("wb") as out:
            self.process = subprocess.Popen([self.python, "-m", "service"], cwd=REPO_ROOT, env=self.env,
                                            stdout=out, stderr=subprocess.STDOUT)
        return self.process

    def output(self) -> str:
        return self.log.read_text(errors="replace") if self.log.exists() else ""

    def wait_ready(self, timeout: float = 60.0) -> None:
        """Until GET /ready answers 200; RuntimeError (with the server's output) when it exits or times out."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"the server exited with {self.process.returncode}:\n{self.output()[-2000:]}")
            try:
                if httpx.get(self.url + "/ready", timeout=2).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.1)
        raise RuntimeError(f"the server was not ready within {timeout:.0f} s:\n{self.output()[-2000:]}")

    def stop(self, timeout: float = 20.0) -> int:
        """SIGTERM (a graceful shutdown), SIGKILL if it has not exited after ``timeout``."""
        if self.process is None or self.process.poll() is not None:
            return self.process.returncode if self.process else 0
        self.process.send_signal(signal.SIGTERM)
        try:
            return self.process.wait(timeout)
        except subprocess.TimeoutExpired:
            self.process.kill()
            return self.process.wait()

    def __enter__(self) -> "ServerProcess":
        self.start()
        try:
            self.wait_ready()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
