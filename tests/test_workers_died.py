"""A script that starts worker processes without a ``__main__`` guard (issue 23's friction): every
spawned worker imports the script and re-runs it, cannot start a pool of its own while it
bootstraps, and dies; the parent then gets one line saying why, not a ``BrokenProcessPool``
traceback."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest


@pytest.mark.parametrize("work", ["render", "train"])
def test_an_unguarded_script_gets_one_line_naming_the_guard(tmp_path, work):
    if work == "render":
        body = """
            from geoloss.scenes.cameras import KINECT_7SCENES
            from geoloss.scenes.render import render_frames
            from geoloss.scenes.suite import build_scene

            scene = build_scene("chess", 0)
            camera = KINECT_7SCENES.scaled(0.1)
            poses = [(i, [0.0, 1.2, 0.0], [1.0, 0.0, 0.0, 0.0], None, None) for i in range(4)]
            list(render_frames(scene, camera, poses, workers=2))
        """
    else:
        body = """
            from geoloss.experiments.runs import LocalProcesses

            list(LocalProcesses(2).map(abs, [-1, -2]))
        """
    script = tmp_path / "unguarded.py"
    script.write_text(textwrap.dedent(body))
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300,
                         cwd=tmp_path)
    assert out.returncode != 0
    last = out.stderr.strip().splitlines()[-1]
    assert "WorkersDied" in last and '__name__ == "__main__"' in last and "workers=1" in last


def test_a_guarded_script_runs_its_workers(tmp_path):
    script = tmp_path / "guarded.py"
    script.write_text(textwrap.dedent("""
        from geoloss.experiments.runs import LocalProcesses

        if __name__ == "__main__":
            print(sorted(r for _, r, _ in LocalProcesses(2).map(abs, [-1, -2])))
    """))
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300,
                         cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[1, 2]"


def test_a_worker_that_dies_is_one_line_too(tmp_path):
    """A worker killed mid-run (here it exits; the kernel's OOM killer does the same) breaks the
    pool: the grid stops with :class:`~geoloss.errors.WorkersDied`, not a ``BrokenProcessPool``."""
    script = tmp_path / "dies.py"
    script.write_text(textwrap.dedent("""
        import os

        from geoloss.experiments.runs import LocalProcesses

        if __name__ == "__main__":
            list(LocalProcesses(2).map(os._exit, [3, 3]))
    """))
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300,
                         cwd=tmp_path)
    assert out.returncode != 0
    assert out.stderr.strip().splitlines()[-1].startswith(
        "geoloss.errors.WorkersDied: training on 2 processes: ")
