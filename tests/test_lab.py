"""``make lab`` (issue 24): JupyterLab starts on the notebooks with the project's kernel and
serves ``/lab``; the chapters it opens run at ``$GEOLOSS_PROFILE``."""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from geoloss import book

ROOT = Path(__file__).resolve().parents[1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_make_lab_serves_the_notebooks_with_the_projects_kernel():
    port = _free_port()
    bin_dir = Path(sys.executable).parent
    env = {**os.environ, "PATH": f"{bin_dir}{os.pathsep}{os.environ['PATH']}"}
    args = f"--no-browser --port {port} --ServerApp.token= --ServerApp.ip=127.0.0.1"  # no token: a local test
    proc = subprocess.Popen(["make", "-s", "lab", f"BIN={bin_dir}", f"LAB_ARGS={args}"],
                            cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        base = f"http://127.0.0.1:{port}"
        deadline = time.time() + 90
        while True:
            try:
                page = urllib.request.urlopen(f"{base}/lab", timeout=5).read().decode()
                break
            except OSError:
                if time.time() > deadline or proc.poll() is not None:
                    raise
                time.sleep(1)
        assert "JupyterLab" in page
        # a real browser load: headless Chromium runs JupyterLab's scripts, which draw the lab's
        # shell and its file browser listing the chapters
        dom = book.rendered_dom(f"{base}/lab")
        assert "jp-LabShell" in dom
        assert re.search(r"jp-DirListing-itemText[^>]*>\s*<span>2\.1-loss-formulations\.ipynb", dom), dom[-2000:]
        listing = json.loads(urllib.request.urlopen(f"{base}/api/contents", timeout=10).read())
        names = {item["name"] for item in listing["content"]}
        assert "2.1-loss-formulations.ipynb" in names  # the notebook dir is notebooks/
        specs = json.loads(urllib.request.urlopen(f"{base}/api/kernelspecs", timeout=10).read())
        argv0 = specs["kernelspecs"][specs["default"]]["spec"]["argv"][0]
        assert Path(argv0).resolve().parent == bin_dir.resolve() or argv0 == "python"  # the .venv's python
    finally:
        os.killpg(proc.pid, 15)
        proc.wait(timeout=30)
