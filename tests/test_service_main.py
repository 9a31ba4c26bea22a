"""`python -m service` and `cffgn serve` on a port already taken: one `error:` line and exit 2."""
from __future__ import annotations

import os
import socket
import subprocess
import sys

import pytest

from robot import cli
from tests.support.paths import REPO_ROOT


@pytest.fixture
def taken_port():
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        yield holder.getsockname()[1]


def test_python_m_service_on_a_taken_port_says_so_in_one_line(taken_port):
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT), "HOST": "127.0.0.1", "PORT": str(taken_port),
           "CFFGN_THREADS": "1"}
    result = subprocess.run([sys.executable, "-m", "service"], cwd=REPO_ROOT, env=env, capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 2
    assert result.stderr == f"error: cannot listen on 127.0.0.1:{taken_port}: Address already in use\n"
    assert result.stdout == ""


def test_cffgn_serve_on_a_taken_port_says_so_in_one_line(taken_port, monkeypatch, capsys):
    for name in ("HOST", "PORT"):  # cffgn serve sets them; monkeypatch puts them back
        monkeypatch.setenv(name, "")
    monkeypatch.setenv("CFFGN_THREADS", "1")
    assert cli.main(["serve", "--host", "127.0.0.1", "--port", str(taken_port)]) == 2
    assert capsys.readouterr().err == f"error: cannot listen on 127.0.0.1:{taken_port}: Address already in use\n"
