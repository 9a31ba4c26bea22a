"""The service as a real server: 32 clients at once, a streamed body cut off at the limit, the
command-line client, and `python -m service` in a process where importing torch fails."""
from __future__ import annotations

import asyncio
import json
import math
import os
import select
import socket
import subprocess
import sys
import textwrap

import cv2
import httpx
import numpy as np
import pytest

from bench.server import free_port
from service import client as grasp_client
from tests.support.paths import REPO_ROOT
from tests.support.live import BODY_LIMIT, model_path, server  # noqa: F401 (fixtures)
from tests.support.live import wait_until_ready
from tests.support.service import depth_png, depth_tiff, disc_scene, png



def test_32_concurrent_requests_each_get_their_own_answer(server):
    # Each client's disc is somewhere else; a mixed-up result would be off by tens of pixels.
    centres = [(260 + 12 * (i % 8), 160 + 15 * (i // 8)) for i in range(32)]

    async def one(http: httpx.AsyncClient, centre):
        rgb, depth = disc_scene(centre=centre, radius=10)
        files = {"rgb": ("rgb.png", png(rgb)), "depth": ("depth.tiff", depth_tiff(depth))}
        response = await http.post(f"{server}/grasp", files=files, params={"roi": "200,100,260,240", "maps": "none"})
        return centre, response

    async def all_at_once():
        async with httpx.AsyncClient(timeout=60) as http:
            return await asyncio.gather(*(one(http, c) for c in centres))

    results = asyncio.run(all_at_once())
    assert len(results) == 32
    for centre, response in results:
        assert response.status_code == 200, response.text
        best = response.json()["grasps"][0]
        assert math.hypot(best["x"] - centre[0], best["y"] - centre[1]) < 2.0, (centre, best)


def test_a_streamed_body_is_refused_before_it_ends(server):
    port = int(server.rsplit(":", 1)[1])
    chunk = b"x" * 65536
    offered = 2 * BODY_LIMIT  # what this client would send if nobody stopped it
    sent = 0
    reply = b""
    with socket.create_connection(("127.0.0.1", port), timeout=10) as conn:
        conn.sendall(b"POST /grasp HTTP/1.1\r\nHost: test\r\nContent-Type: application/json\r\n"
                     b"Transfer-Encoding: chunked\r\n\r\n")
        while sent < offered:
            try:
                conn.sendall(b"%x\r\n%s\r\n" % (len(chunk), chunk))
            except (ConnectionResetError, BrokenPipeError):
                break
            sent += len(chunk)
            if select.select([conn], [], [], 0.05 if sent > BODY_LIMIT else 0)[0]:
                break  # the server has answered
        try:
            while not reply.rstrip().endswith(b"}"):
                data = conn.recv(65536)
                if not data:
                    break
                reply += data
        except ConnectionResetError:
            pass
    assert sent < offered
    head, _, body = reply.partition(b"\r\n\r\n")
    assert head.startswith(b"HTTP/1.1 413"), reply[:200]
    assert json.loads(body)["error"] == "body_too_large"


def test_command_line_client_prints_and_draws(server, tmp_path, capsys):
    rgb, depth = disc_scene(centre=(330, 250))
    (tmp_path / "rgb.png").write_bytes(png(rgb))
    (tmp_path / "depth.png").write_bytes(depth_png(depth))
    overlay = tmp_path / "overlay.png"
    code = grasp_client.main([str(tmp_path / "rgb.png"), str(tmp_path / "depth.png"), "--url", server,
                              "--fx", "600", "--fy", "600", "--cx", "320", "--cy", "240", "--top-k", "2",
                              "--approach", "table", "--save", str(overlay)])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "1 grasp(s) from controlled-test-model" in out
    assert "x=330" in out or "x=329" in out
    assert "camera xyz=" in out and "on the table (tilt 0 deg): opening=" in out  # a level table
    assert "checks: passed" in out or "checks: failed " in out
    drawn = cv2.imread(str(overlay))
    original = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    changed = np.any(drawn != original, axis=2)
    near = np.zeros_like(changed)
    near[250 - 30:250 + 30, 330 - 30:330 + 30] = True
    assert (changed & near).sum() > 50  # the rectangle is drawn around the disc (length 30 px)...
    far = np.ones_like(changed)
    far[250 - 80:250 + 80, 330 - 80:330 + 80] = False
    assert not (changed & far).any()  # ...and nowhere else


def test_command_line_client_without_the_checks(server, tmp_path, capsys):
    rgb, depth = disc_scene(centre=(330, 250))
    (tmp_path / "rgb.png").write_bytes(png(rgb))
    (tmp_path / "depth.png").write_bytes(depth_png(depth))
    code = grasp_client.main([str(tmp_path / "rgb.png"), str(tmp_path / "depth.png"), "--url", server,
                              "--no-checks", "--json"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert [g["checks"] for g in json.loads(out)["grasps"]] == [None]


def test_command_line_client_reports_errors(server, tmp_path, capsys):
    rgb, depth = disc_scene()
    (tmp_path / "rgb.png").write_bytes(png(rgb))
    (tmp_path / "depth.png").write_bytes(depth_png(depth[:100]))
    code = grasp_client.main([str(tmp_path / "rgb.png"), str(tmp_path / "depth.png"), "--url", server])
    assert code == 1
    assert "422" in capsys.readouterr().err
    assert grasp_client.main([str(tmp_path / "missing.png"), str(tmp_path / "depth.png")]) == 2


TORCH_BLOCKER = textwrap.dedent("""
    import sys

    class RefuseTorch:
        def find_spec(self, name, path=None, target=None):
            if name == "torch" or name.startswith("torch."):
                raise ImportError("torch is not allowed in the grasp service")
            return None

    sys.meta_path.insert(0, RefuseTorch())
""")


def test_service_serves_where_torch_cannot_be_imported(model_path, tmp_path):
    (tmp_path / "sitecustomize.py").write_text(TORCH_BLOCKER)
    probe = subprocess.run([sys.executable, "-c", "import torch"], env={**os.environ, "PYTHONPATH": str(tmp_path)},
                           capture_output=True, text=True)
    assert probe.returncode != 0 and "not allowed" in probe.stderr  # the blocker works

    port = free_port()
    env = {**os.environ, "PYTHONPATH": f"{tmp_path}{os.pathsep}{REPO_ROOT}", "CFFGN_MODEL": str(model_path),
           "HOST": "127.0.0.1", "PORT": str(port), "CFFGN_THREADS": "1"}
    process = subprocess.Popen([sys.executable, "-m", "service"], cwd=REPO_ROOT, env=env,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        wait_until_ready(port, process, "the service without torch")
        rgb, depth = disc_scene(centre=(330, 250))
        result = grasp_client.request_grasps(f"http://127.0.0.1:{port}", png(rgb), depth_png(depth), {})
        best = result["grasps"][0]
        assert math.hypot(best["x"] - 330, best["y"] - 250) < 2.0
    finally:
        process.terminate()
        output = process.communicate(timeout=20)[0]
    assert "torch" not in output.lower() or "not allowed" not in output


def test_service_refuses_to_start_without_a_model(tmp_path):
    env = {**os.environ, "CFFGN_MODEL": str(tmp_path / "missing.onnx"), "PYTHONPATH": str(REPO_ROOT)}
    result = subprocess.run([sys.executable, "-m", "service"], cwd=REPO_ROOT, env=env, capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 2
    assert "model file not found" in result.stderr and "Traceback" not in result.stderr
    result = subprocess.run([sys.executable, "-m", "service"], cwd=REPO_ROOT, env={**env, "PORT": "x"},
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "PORT" in result.stderr
