"""Bad input to the navigation readers and the book: ROS map_server YAML, ROS bags, profile YAML,
and Ctrl-C during ``geoloss book`` — one line naming the user's file, nothing half-written."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import nbformat
import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.typesys import Stores, get_typestore

from geoloss import book, cli
from geoloss.errors import DataError
from geoloss.navigation import FloorMap, read_map_server
from geoloss.navigation.bags import MSGTYPES, TOPICS, read_drive_bag, write_drive_bag

from conftest import one_line_error as _one_line_error
from conftest import run_cli as _run

# --- ROS map_server YAML (navigation.read_map_server) -----------------------------------------------

_GOOD = {"image": "map.pgm", "resolution": "0.05", "origin": "[-1.0, -2.0, 0.0]", "negate": "0",
         "occupied_thresh": "0.65", "free_thresh": "0.196"}


def _map_yaml(**fields: str | None) -> str:
    """A map YAML of :data:`_GOOD`'s fields with ``fields`` replaced (``None``: left out)."""
    merged = {**_GOOD, **fields}
    return "".join(f"{k}: {v}\n" for k, v in merged.items() if v is not None)


# (case, the YAML's bytes, the field the error names, the line it names (None: no line), what it says)
_BAD_MAPS = [
    ("resolution-negative", _map_yaml(resolution="-0.05"), "resolution", 2, "positive finite"),
    ("resolution-zero", _map_yaml(resolution="0"), "resolution", 2, "positive finite"),
    ("resolution-nan", _map_yaml(resolution=".nan"), "resolution", 2, "positive finite"),
    ("resolution-inf", _map_yaml(resolution=".inf"), "resolution", 2, "positive finite"),
    ("resolution-text", _map_yaml(resolution="fine"), "resolution", 2, "positive finite"),
    ("resolution-huge-int", _map_yaml(resolution="1" + "0" * 400), "resolution", 2, "positive finite"),
    ("origin-two-numbers", _map_yaml(origin="[1, 2]"), "origin", 3, "three finite numbers"),
    ("origin-four-numbers", _map_yaml(origin="[1, 2, 0, 0]"), "origin", 3, "three finite numbers"),
    ("origin-nan", _map_yaml(origin="[0, .nan, 0]"), "origin", 3, "three finite numbers"),
    ("origin-text", _map_yaml(origin="[0, a, 0]"), "origin", 3, "three finite numbers"),
    ("origin-scalar", _map_yaml(origin="0"), "origin", 3, "three finite numbers"),
    ("origin-rotated", _map_yaml(origin="[0, 0, 0.5]"), "origin", 3, "rotated map"),
    ("negate-2", _map_yaml(negate="2"), "negate", 4, "0 or 1"),
    ("negate-text", _map_yaml(negate="maybe"), "negate", 4, "0 or 1"),
    ("image-missing", _map_yaml(image="elsewhere.pgm"), "image", 1, "no such file"),
    ("image-list", _map_yaml(image="[map.pgm]"), "image", 1, "path of the map's image"),
    ("image-empty", _map_yaml(image="''"), "image", 1, "path of the map's image"),
    ("image-number", _map_yaml(image="7"), "image", 1, "path of the map's image"),
    ("occupied-above-1", _map_yaml(occupied_thresh="1.5"), "occupied_thresh", 5, "in [0, 1]"),
    ("free-below-0", _map_yaml(free_thresh="-0.1"), "free_thresh", 6, "in [0, 1]"),
    ("free-text", _map_yaml(free_thresh="low"), "free_thresh", 6, "in [0, 1]"),
    ("lacks-origin", _map_yaml(origin=None), None, None, "lacks origin"),
    ("a-list", "- image: map.pgm\n- resolution: 0.05\n", None, None, "must be a mapping"),
    ("a-scalar", "just a map\n", None, None, "must be a mapping"),
    ("not-utf8", _map_yaml(image="m\xe9.pgm").encode("latin-1"), None, 1, "not UTF-8"),
    ("not-yaml", _map_yaml(origin="[0, 0"), None, 4, "not a readable map YAML (expected ',' or ']'"),
    ("python-tag", _map_yaml(image="!!python/object/apply:os.system ['touch {marker}']"), None, 1,
     "could not determine a constructor"),
]


@pytest.mark.parametrize(("text", "field", "line", "says"), [c[1:] for c in _BAD_MAPS],
                         ids=[c[0] for c in _BAD_MAPS])
def test_a_bad_map_yaml_is_one_line_naming_the_yaml_and_the_field(tmp_path, text, field, line, says):
    FloorMap(np.zeros((4, 5), np.uint8), 0.05).write_map_server(tmp_path / "map.yaml")  # map.pgm exists
    path = tmp_path / "map.yaml"
    marker = tmp_path / "ran"
    data = text if isinstance(text, bytes) else text.replace("{marker}", str(marker)).encode()
    path.write_bytes(data)
    with pytest.raises(DataError) as caught:
        read_map_server(path)
    message = str(caught.value)
    assert "\n" not in message and says in message, message
    assert message.startswith(f"{path}:{line}: " if line else f"{path}: "), message
    if field is not None:
        assert message.split(": ", 2)[1].startswith(f"{field} "), message
    assert not marker.exists()  # the tag was refused, not run
    assert caught.value.path == path


def test_a_good_map_yaml_with_its_image_elsewhere_still_reads(tmp_path):
    FloorMap(np.zeros((4, 5), np.uint8), 0.05).write_map_server(tmp_path / "maps" / "map.yaml")
    (tmp_path / "yaml").mkdir()
    path = tmp_path / "yaml" / "map.yaml"
    path.write_text(_map_yaml(image="../maps/map.pgm", negate="1", occupied_thresh="1", free_thresh="0"))
    floor = read_map_server(path)
    assert floor.shape == (4, 5) and floor.resolution == pytest.approx(0.05)


# --- ROS bags without images (navigation.read_drive_bag) ------------------------------------------------


def _drive(n=5):
    times = np.arange(n) * 0.1
    truth = np.column_stack([np.linspace(0, 1, n), np.zeros(n), np.zeros(n)])
    return times, truth, truth + 0.01


@pytest.mark.parametrize("fmt", ["ros1", "ros2"])
def test_a_bag_without_an_image_topic_is_refused_naming_its_topics(tmp_path, fmt):
    path = write_drive_bag(tmp_path / ("drive.bag" if fmt == "ros1" else "drive"), *_drive(), images=None,
                           fmt=fmt)
    with pytest.raises(DataError) as caught:
        read_drive_bag(path)
    message = str(caught.value)
    assert "\n" not in message and message.startswith(f"{path}: no sensor_msgs/msg/Image or "), message
    for topic in (TOPICS["odometry"], TOPICS["tf"], TOPICS["ground_truth"]):
        assert topic in message
    with pytest.raises(DataError, match="no sensor_msgs/msg/Image"):
        read_drive_bag(path, images=False)  # image times alone need the topic too


def test_a_bag_whose_image_topic_has_no_message_is_refused(tmp_path):
    """An image topic (a connection) with no message on it, as a recording cut short leaves one."""
    store = get_typestore(Stores.ROS1_NOETIC)
    t = store.types
    path = tmp_path / "silent_camera.bag"
    with Ros1Writer(path) as writer:
        odom = writer.add_connection(TOPICS["odometry"], MSGTYPES["odometry"], typestore=store)
        writer.add_connection(TOPICS["image"], MSGTYPES["image"], typestore=store)
        for k in range(3):
            header = t["std_msgs/msg/Header"](seq=k, stamp=t["builtin_interfaces/msg/Time"](sec=100 + k, nanosec=0),
                                              frame_id="odom")
            pose = t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](x=0.1 * k, y=0.0, z=0.0),
                                               orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))
            zero = t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
            msg = t["nav_msgs/msg/Odometry"](
                header=header, child_frame_id="base_footprint",
                pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
                twist=t["geometry_msgs/msg/TwistWithCovariance"](
                    twist=t["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=np.zeros(36)))
            writer.write(odom, (100 + k) * 10**9, store.serialize_ros1(msg, odom.msgtype))
    with pytest.raises(DataError) as caught:
        read_drive_bag(path)
    assert str(caught.value) == f"{path}: the image topic {TOPICS['image']} has no message"


# --- book/params/<profile>.yaml ---------------------------------------------------------------------------


@pytest.fixture
def tiny_book(tmp_path, monkeypatch):
    """A book of one chapter (``one``), which ``geoloss book`` builds (``BookLayout.default``)."""
    root = tmp_path / "tiny"
    (root / "notebooks").mkdir(parents=True)
    (root / "book" / "params").mkdir(parents=True)
    (root / "book" / "_toc.yml").write_text("format: jb-book\nroot: intro\nchapters:\n  - file: chapters/one\n")
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell("profile = 'smoke'\nvalue = 1", metadata={"tags": ["parameters"]})]
    nbformat.write(nb, root / "notebooks" / "one.ipynb")
    layout = book.BookLayout(root)
    monkeypatch.setattr(book.BookLayout, "default", classmethod(lambda cls: layout))
    ran: list = []
    monkeypatch.setattr(book, "execute_notebook", lambda *a, **k: ran.append(a) or 0.0)
    return layout, ran


@pytest.mark.parametrize(("text", "line", "says"), [
    ("notebooks:\n  one: {value: 'caf\xe9'}\n".encode("latin-1"), 2, "not UTF-8 text (byte 0xe9"),
    (b"- one\n- two\n", None, "a profile must be a mapping"),
    (b"smoke\n", None, "a profile must be a mapping"),
    (b"notebooks:\n  one: [value, 2]\n", 2, "one's parameters must be a mapping"),
    (b"notebooks:\n  one: !!python/object/apply:os.system ['true']\n", 2,
     "invalid YAML: could not determine a constructor"),
    (b"notebooks:\n  one: {value: 1\n", 3, "invalid YAML: expected ',' or '}'"),
], ids=["not-utf8", "a-list", "a-scalar", "entry-a-list", "python-tag", "unclosed-flow"])
def test_a_bad_profile_is_one_line_naming_it(tiny_book, capsys, text, line, says):
    layout, ran = tiny_book
    path = layout.params / "mine.yaml"
    path.write_bytes(text)
    code, _, err = _run(["book", "--profile", "mine", "--no-html"], capsys)
    message = _one_line_error(err)
    where = f"{path}:{line}: " if line else f"{path}: "
    assert code == 2 and message.startswith(f"geoloss: error: {where}") and says in message, message
    assert ran == []  # stopped before any notebook ran


def test_an_empty_profile_runs_every_chapter_with_its_defaults(tiny_book, capsys):
    layout, ran = tiny_book
    (layout.params / "empty.yaml").write_bytes(b"")
    assert _run(["book", "--profile", "empty", "--no-html"], capsys)[0] == 0
    assert len(ran) == 1


# --- a dead kernel ---------------------------------------------------------------------------------------------


def _notebook(path: Path, *sources: str) -> Path:
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell("profile = 'smoke'", metadata={"tags": ["parameters"]}),
                *(nbformat.v4.new_code_cell(s) for s in sources)]
    nb.metadata["kernelspec"] = {"display_name": "Python 3", "language": "python", "name": "python3"}
    path.parent.mkdir(parents=True, exist_ok=True)
    nbformat.write(nb, path)
    return path


@pytest.mark.slow
def test_a_kernel_that_dies_is_a_failed_chapter_not_a_traceback(tmp_path):
    src = _notebook(tmp_path / "notebooks" / "dies.ipynb", "import os, signal\nos.kill(os.getpid(), signal.SIGKILL)")
    out = tmp_path / "book" / "chapters" / "dies.ipynb"
    with pytest.raises(book.NotebookFailed) as caught:
        book.execute_notebook(src, out, {"profile": "smoke"})
    message = str(caught.value)
    assert "\n" not in message and message.startswith(f"{src}: the kernel died"), message
    assert (tmp_path / "book" / "_build" / "logs" / "dies.log").is_file()
    assert (tmp_path / "book" / "_build" / "failed" / "dies.ipynb").is_file()
    assert list(out.parent.iterdir()) == []  # nothing half-written where the book reads chapters


# --- Ctrl-C during `geoloss book` ----------------------------------------------------------------------------


def test_an_interrupted_runs_teardown_is_quiet_and_not_cut_short(caplog):
    """What papermill does on Ctrl-C, without a kernel: the interrupt leaves the cell's task
    pending, the teardown runs the loop again (the task then fails: "Kernel died"), and a second
    Ctrl-C comes during it. The teardown completes, nothing is logged, one KeyboardInterrupt."""
    import asyncio
    import gc

    loop = asyncio.new_event_loop()
    finished = []

    async def cell():
        await asyncio.sleep(0.2)
        raise RuntimeError("Kernel died")  # the pending task's end, during the teardown

    async def teardown():
        os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C again: ignored
        await asyncio.sleep(0.4)
        finished.append(True)

    before = signal.getsignal(signal.SIGINT)  # Python's default, or SIG_IGN under nohup / `&`
    try:
        with pytest.raises(KeyboardInterrupt):
            interruption = book._Interruption()
            with interruption:
                try:
                    loop.call_later(0.05, os.kill, os.getpid(), signal.SIGINT)
                    loop.run_until_complete(cell())
                finally:
                    loop.run_until_complete(teardown())
            interruption.reraise()
        gc.collect()
    finally:
        loop.close()
    assert finished == [True]
    assert [r.getMessage() for r in caplog.records if r.name in ("asyncio", "papermill")] == []
    assert signal.getsignal(signal.SIGINT) is before  # restored


def _import_interrupted():
    try:
        raise KeyboardInterrupt
    except KeyboardInterrupt as err:
        raise ImportError("initialization failed") from err  # as scipy's extension modules do


@pytest.mark.parametrize("where", ["parser", "parser-import", "subcommand-import"])
def test_ctrl_c_while_the_cli_imports_is_one_line(monkeypatch, capsys, where):
    """Ctrl-C in the second or so that ``geoloss`` spends importing its subcommands' modules."""
    if where == "parser":
        monkeypatch.setattr(cli, "build_parser", lambda: (_ for _ in ()).throw(KeyboardInterrupt))
    elif where == "parser-import":
        monkeypatch.setattr(cli, "build_parser", _import_interrupted)
    else:
        monkeypatch.setattr(book, "build", lambda *a: _import_interrupted())
    code, _, err = _run(["book", "--no-html"], capsys)
    assert code == 130 and _one_line_error(err) == "geoloss: interrupted"


def test_an_import_error_of_its_own_is_not_an_interrupt(monkeypatch):
    monkeypatch.setattr(book, "build", lambda *a: (_ for _ in ()).throw(ImportError("no module named x")))
    with pytest.raises(ImportError, match="no module named x"):
        cli.main(["book", "--no-html"])


def _kernels_of(marker: str) -> list[int]:
    """The ipykernel processes whose environment holds ``marker`` (this test's GEOLOSS_CACHE=...)."""
    found = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            env = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:  # gone, or not ours to read
            continue
        if marker.encode() in env and b"ipykernel" in cmd:
            found.append(int(pid))
    return found


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("when", ["kernel-starting", "cell-running"])
def test_ctrl_c_during_geoloss_book_is_one_line_and_leaves_no_kernel_or_partial_chapter(tmp_path, when):
    """``geoloss book`` in a terminal's process group (its own session here), SIGINT to the group
    as Ctrl-C sends it: while the kernel starts, or while a cell sleeps."""
    root = tmp_path / "tiny"
    (root / "book" / "params").mkdir(parents=True)
    (root / "book" / "_toc.yml").write_text("format: jb-book\nroot: intro\nchapters:\n  - file: chapters/slow\n")
    (root / "book" / "params" / "smoke.yaml").write_text("notebooks:\n  slow: {}\n")
    running = tmp_path / "running"
    _notebook(root / "notebooks" / "slow.ipynb",
              f"import pathlib, time\npathlib.Path({str(running)!r}).touch()\ntime.sleep(120)")
    chapter = root / "book" / "chapters" / "slow.ipynb"
    chapter.parent.mkdir(parents=True)
    chapter.write_bytes(b"an older executed copy")  # stale (no key): executed again
    cache = tmp_path / "cache"
    script = textwrap.dedent(f"""
        import sys
        from pathlib import Path
        from geoloss import book, cli
        book.BookLayout.default = classmethod(lambda cls: cls(Path({str(root)!r})))
        sys.exit(cli.main(["book", "--profile", "smoke", "--no-html"]))
    """)
    marker = f"GEOLOSS_CACHE={cache}"
    # files, not pipes: a kernel left running would hold a pipe open (and communicate() wait for it)
    with open(tmp_path / "stdout", "wb") as out, open(tmp_path / "stderr", "wb") as errors:
        proc = subprocess.Popen([sys.executable, "-c", script], stdout=out, stderr=errors,
                                env={**os.environ, "GEOLOSS_CACHE": str(cache)}, start_new_session=True)
    try:
        deadline = time.monotonic() + 45
        while time.monotonic() < deadline and proc.poll() is None:
            if (running.exists() if when == "cell-running" else _kernels_of(marker)):
                break
            time.sleep(0.05)
        assert proc.poll() is None and time.monotonic() < deadline, f"no {when} within 45 s"
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(timeout=40)
        # at once: an orphaned kernel would notice its parent is gone only a second or so later
        left = _kernels_of(marker)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    err = (tmp_path / "stderr").read_text()
    assert proc.returncode == 130, err
    assert [ln for ln in err.splitlines() if ln.strip()] == ["geoloss: interrupted"], err
    assert left == []  # the kernel was shut down
    assert chapter.read_bytes() == b"an older executed copy"  # untouched, and no temporary beside it
    assert [p.name for p in chapter.parent.iterdir()] == ["slow.ipynb"]
