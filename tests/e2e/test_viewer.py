"""``armplan view`` in a real browser: the driver (on the emulator) and the
viewer run as processes on loopback Zenoh; headless Chromium loads the page
and its screenshots must show the table with the workspace map's colours,
the totem, the planned tool path and the arm, and the arm must move when
the driver executes a trajectory.

Skipped only where no Chromium is installed (CI installs Debian's
``chromium`` package; see .ci/run).
"""

from __future__ import annotations

import base64
import contextlib
import io
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.request import urlopen

import numpy as np
import pytest
import zenoh

from driver.moves import chain
from scenes.model import Robot
from tests.e2e.conftest import (
    PREFIX,
    REPO,
    Stack,
    alive,
    copy_deploy_configs,
    free_port,
    socket_dir,
    start_stack,
    unix,
    wait_for,
)
from tests.zenoh_client import client_session, query

pytestmark = pytest.mark.timeout(240)

CHROMIUM = next(
    (p for p in map(shutil.which, ("chromium", "chromium-browser", "google-chrome")) if p), None
)
WINDOW = (1000, 800)
Q1_TURN = 1.2
"""Base yaw of the second screenshot [rad]."""


class Browser:
    """Headless Chromium driven over the DevTools protocol: real time, no
    virtual time budget (the page keeps a websocket open and animates)."""

    def __init__(self, profile: Path) -> None:
        assert CHROMIUM is not None
        self.process = subprocess.Popen(
            [
                CHROMIUM,
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--enable-unsafe-swiftshader",  # WebGL in software, without a GPU
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--no-first-run",
                f"--user-data-dir={profile}",
                f"--window-size={WINDOW[0]},{WINDOW[1]}",
                "--remote-debugging-address=127.0.0.1",
                "--remote-debugging-port=0",
                "about:blank",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        port_file = profile / "DevToolsActivePort"
        wait_for(port_file.is_file, 60.0, "Chromium's DevTools port")
        self.port = int(port_file.read_text().split()[0])
        self.socket = None
        self._attach(lambda target: True)

    def _attach(self, wanted) -> None:  # type: ignore[no-untyped-def]
        """(Re)connect to the page target ``wanted`` picks."""
        from websockets.sync.client import connect

        def find():  # type: ignore[no-untyped-def]
            targets = json.loads(
                urlopen(f"http://127.0.0.1:{self.port}/json/list", timeout=10).read()
            )
            return next((t for t in targets if t["type"] == "page" and wanted(t)), None)

        page = wait_for(find, 30.0, "a page target")
        if self.socket is not None:
            self.socket.close()
        self.socket = connect(page["webSocketDebuggerUrl"], max_size=None, open_timeout=20)
        self._id = 0

    def navigate(self, url: str, **metrics: Any) -> None:
        """Open ``url``. Chromium may swap the renderer for a new site and
        detach the old target ("Not attached to an active page"), so attach
        to the page showing ``url`` afterwards and set the metrics there."""
        self.call("Page.navigate", url=url)
        self._attach(lambda target: target.get("url", "").startswith(url.rstrip("/")))
        if metrics:
            self.call("Emulation.setDeviceMetricsOverride", **metrics)

    def call(self, method: str, **params: Any) -> dict[str, Any]:
        self._id += 1
        self.socket.send(json.dumps({"id": self._id, "method": method, "params": params}))
        while True:
            message = json.loads(self.socket.recv(timeout=60))
            if message.get("id") == self._id:
                assert "error" not in message, message
                return message["result"]

    def screenshot(self) -> np.ndarray:
        from PIL import Image

        data = base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])
        return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.socket.close()
        self.process.terminate()
        try:
            self.process.wait(10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(5)


def _settled(browser: Browser, out: Path, timeout_s: float = 60.0) -> dict[str, np.ndarray]:
    """Screenshots once a second until two in a row agree on the arm and the
    cells (the page has loaded, connected and faded its objects in)."""
    deadline = time.monotonic() + timeout_s
    previous: dict[str, np.ndarray] | None = None
    while True:
        image = browser.screenshot()
        classes = _classes(image)
        counts = {k: int(v.sum()) for k, v in classes.items()}
        if previous is not None and counts["arm"] > 0:
            same = all(
                abs(counts[k] - int(previous[k].sum())) <= 0.02 * max(counts[k], 50)
                for k in ("arm", "green", "red")
            )
            if same or time.monotonic() > deadline:
                from PIL import Image

                Image.fromarray(image).save(out)
                return classes
        elif time.monotonic() > deadline:
            raise AssertionError(f"the page never showed the arm: {counts}")
        previous = classes
        time.sleep(1.0)


def _classes(image: np.ndarray) -> dict[str, np.ndarray]:
    """Masks of the scene's colours (transport.viewer.COLORS) by hue, the
    GUI's panels (top corners) left out."""
    from matplotlib.colors import rgb_to_hsv

    hsv = rgb_to_hsv(image / 255.0)
    hue, sat, val = hsv[..., 0] * 360.0, hsv[..., 1], hsv[..., 2]
    scene_area = np.ones(image.shape[:2], bool)
    scene_area[:170, :340] = False  # the "software WebGL" notice
    scene_area[:110, 640:] = False  # the control panel
    vivid = (sat > 0.3) & (val > 0.25) & scene_area
    return {
        "arm": vivid & (hue > 290) & (hue < 325),
        "path": vivid & (hue > 180) & (hue < 200),
        "green": vivid & (hue > 100) & (hue < 140),
        "yellow": vivid & (hue > 40) & (hue < 60),
        "tilted": vivid & (hue > 210) & (hue < 240),
        "red": vivid & ((hue < 8) | (hue > 352)),
        "totem": vivid & (hue > 20) & (hue < 35),
    }


@pytest.fixture(scope="module")
def viewer_stack(tmp_path_factory, robot: Robot) -> Iterator[tuple[Stack, str, str]]:
    if CHROMIUM is None:
        pytest.skip("Chromium is not installed (Debian: apt-get install -y chromium)")
    workdir = tmp_path_factory.mktemp("viewer")
    sockets = socket_dir()
    stack = Stack("", unix(sockets, "driver"), workdir, sockets)
    # as start_stack: the driver's own --sim defaults
    stack.spawn("driver", "driver", "--sim", "--listen", stack.driver_ep)
    # drawn: a swing toward the camera (-y); executed: a turn away from it (+y)
    swing = chain(robot, [robot.q_home, robot.q_home + np.array([-1.0, 0, 0, 0, 0])])
    drawn = workdir / "swing.json"
    drawn.write_text(json.dumps(swing.to_json()))
    turn = chain(robot, [robot.q_home, robot.q_home + np.array([Q1_TURN, 0, 0, 0, 0])])
    trajectory = workdir / "turn.json"
    trajectory.write_text(json.dumps(turn.to_json()))
    port = free_port()
    log = (workdir / "viewer.log").open("ab")
    viewer = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "transport.viewer",
            "--port",
            str(port),
            "--connect",
            stack.driver_ep,
            "--trajectory",
            str(drawn),
        ],
        cwd=workdir,
        stdout=log,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        env={**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONPATH": str(REPO)},
    )
    stack.processes["viewer"] = viewer
    client = client_session([stack.driver_ep])
    try:
        wait_for(lambda: f"{PREFIX}/alive/driver" in alive(client), 90.0, "the driver", stack)
        _wait_viewer(stack)
        stack.client = client  # type: ignore[attr-defined]
        yield stack, f"http://127.0.0.1:{port}/", str(trajectory)
    finally:
        client.close()
        for process in stack.processes.values():
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        stack.stop_all()


def _wait_viewer(stack: Stack) -> None:
    """Until the viewer prints its address; its log if it exits first."""
    viewer = stack.processes["viewer"]
    wait_for(
        lambda: (
            viewer.poll() is not None or "armplan view: http://127.0.0.1:" in stack.log("viewer")
        ),
        90.0,
        "the viewer",
        stack,
    )
    assert viewer.poll() is None, f"the viewer exited:\n{stack.log('viewer')[-3000:]}"


def _listening(port: int) -> set[str]:
    """Local addresses listening on a TCP port, from /proc/net/tcp{,6}."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with contextlib.suppress(OSError), open(table) as lines:
            for line in list(lines)[1:]:
                local, state = line.split()[1], line.split()[3]
                address, hex_port = local.rsplit(":", 1)
                if state == "0A" and int(hex_port, 16) == port:
                    found.add(address)
    return found


def test_viewer_serves_on_loopback_only(viewer_stack: tuple[Stack, str, str]) -> None:
    _, url, _ = viewer_stack
    port = int(url.rsplit(":", 1)[1].strip("/"))
    # 127.0.0.1 as /proc/net/tcp writes it (little-endian hex); nothing on 0.0.0.0 or ::
    assert _listening(port) == {"0100007F"}


def test_page_shows_table_map_totem_path_and_arm_following_the_driver(
    viewer_stack: tuple[Stack, str, str], robot: Robot, tmp_path: Path
) -> None:
    stack, url, trajectory_file = viewer_stack
    client = stack.client  # type: ignore[attr-defined]
    stack.trajectory_file = trajectory_file  # type: ignore[attr-defined]

    browser = Browser(tmp_path / "profile")
    try:
        browser.navigate(url, width=WINDOW[0], height=WINDOW[1], deviceScaleFactor=1,
                         mobile=False)
        _check_page(browser, stack, client, tmp_path)
    finally:
        browser.close()


def _check_page(browser: Browser, stack: Stack, client: Any, tmp_path: Path) -> None:
    # the arm at home, as the driver reports it
    home = _settled(browser, tmp_path / "home.png")
    counts = {name: int(mask.sum()) for name, mask in home.items()}
    print(f"pixels at home: {counts}")
    # the map of the lab table: 36 green, 24 tilted, 21 red cells, no
    # yellow one at the 45 mm grasp height (tests/data/ik_map_lab.json)
    assert counts["green"] > 2000, counts
    assert counts["red"] > 1000, counts
    assert counts["tilted"] > 400, counts
    assert counts["totem"] > 50, counts
    assert counts["path"] > 200, counts
    assert counts["arm"] > 3000, counts

    # the driver turns the base: the drawn arm follows its state
    states: list[dict] = []
    subscriber = client.declare_subscriber(
        f"{PREFIX}/state", lambda s: states.append(json.loads(s.payload.to_bytes()))
    )
    try:
        trajectory = json.loads(Path(stack.trajectory_file).read_text())  # type: ignore[attr-defined]
        replies = query(client, f"{PREFIX}/command/execute", {"version": 1, **trajectory})
        assert replies and replies[0][0] == "ok" and replies[0][1]["accepted"], replies
        wait_for(
            lambda: (
                states
                and states[-1]["status"] == "idle"
                and abs(states[-1]["q_rad"][0] - Q1_TURN) < 0.01
            ),
            60.0,
            "the turn",
            stack,
        )
    finally:
        subscriber.undeclare()
    time.sleep(0.5)  # the viewer's last update (it sends at most 30 per second)
    turned = _settled(browser, tmp_path / "turned.png")

    def centroid(mask: np.ndarray) -> np.ndarray:
        rows, cols = np.nonzero(mask)
        return np.array([cols.mean(), rows.mean()])

    assert turned["arm"].sum() > 3000
    moved_px = float(np.linalg.norm(centroid(turned["arm"]) - centroid(home["arm"])))
    overlap = (turned["arm"] & home["arm"]).sum() / max(1, home["arm"].sum())
    print(
        f"arm: {int(home['arm'].sum())} px at home, {int(turned['arm'].sum())} px turned, "
        f"centroid moved {moved_px:.0f} px, overlap {overlap:.2f}"
    )
    # seen from the -y side, +x is to the right: turning toward +y pulls the arm in
    assert centroid(turned["arm"])[0] < centroid(home["arm"])[0] - 30.0
    assert moved_px > 40.0, moved_px
    assert overlap < 0.6, overlap
    # the page's own text: the state line of the control panel
    text = browser.call(
        "Runtime.evaluate", expression="document.body.innerText", returnByValue=True
    )["result"]["value"]
    shown = re.search(r"state:\s*(\w+) · q = \[([-+0-9., ]+)\] deg", text)
    assert shown is not None, text
    assert shown.group(1) == "idle"
    q_shown_deg = [float(v) for v in shown.group(2).split(",")]
    assert abs(q_shown_deg[0] - math.degrees(Q1_TURN)) < 0.5, q_shown_deg
    # a trajectory put on <prefix>/view/trajectory replaces the drawn path (put
    # again every few seconds: a put may be dropped under congestion, by design)
    last_put = [0.0]

    def new_path() -> dict[str, np.ndarray] | None:
        if time.monotonic() - last_put[0] > 3.0:
            client.put(
                f"{PREFIX}/view/trajectory",
                json.dumps(trajectory),
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
            last_put[0] = time.monotonic()
            time.sleep(0.5)
        classes = _classes(browser.screenshot())
        path = classes["path"]
        shared = (path & turned["path"]).sum() / max(1, turned["path"].sum())
        return classes if path.sum() > 100 and shared < 0.5 else None

    redrawn = wait_for(new_path, 30.0, "the path put on view/trajectory", stack)
    print(f"path: {int(turned['path'].sum())} px before, {int(redrawn['path'].sum())} px after")
    # the table did not move
    assert abs(int(turned["green"].sum()) - counts["green"]) < 0.25 * counts["green"]
    _check_world(browser, stack, client, redrawn)


def _check_world(browser: Browser, stack: Stack, client: Any, before: dict) -> None:
    """The totems follow <prefix>/world/changes (whoever publishes it): an
    invalid world is ignored, a valid one replaces the drawn totems."""

    def centroid(mask: np.ndarray) -> np.ndarray:
        rows, cols = np.nonzero(mask)
        return np.array([cols.mean(), rows.mean()])

    bad = {"version": 1, "revision": 6, "totems": [{"id": "a", "cell": [9, 5]},
                                                    {"id": "b", "cell": [9, 5]}]}
    good = {"version": 1, "revision": 7, "totems": [
        {"id": "a", "cell": [9, 5], "status": "known"},
        {"id": "b", "cell": [9, 3], "status": "unknown"},
        {"id": "c", "cell": [2, 2], "status": "held"}]}  # drawn in the gripper, not in (2, 2)
    last_put = [0.0]

    def world_shown() -> dict[str, np.ndarray] | None:
        if time.monotonic() - last_put[0] > 3.0:  # again: a put may be dropped, by design
            for message in (bad, good):
                client.put(f"{PREFIX}/world/changes", json.dumps(message),
                           congestion_control=zenoh.CongestionControl.BLOCK)
            last_put[0] = time.monotonic()
            time.sleep(0.5)
        text = browser.call("Runtime.evaluate", expression="document.body.innerText",
                            returnByValue=True)["result"]["value"]
        if "world: revision 7 · 3 totems (1 unknown, 1 held)" not in text:
            assert "revision 6" not in text, text  # two totems in one cell: never drawn
            return None
        classes = _classes(browser.screenshot())
        return classes if classes["totem"].sum() > 50 else None

    after = wait_for(world_shown, 30.0, "the world put on world/changes", stack)
    moved = centroid(after["totem"]) - centroid(before["totem"])
    print(f"totem: centroid moved {moved.round()} px")
    # from (2, 2), behind and left of the robot, to (9, 5), in front of it
    assert np.linalg.norm(moved) > 60.0, moved
    assert "bad world" in stack.log("viewer")


def test_viewer_reads_the_state_through_the_access_controlled_setup(tmp_path: Path) -> None:
    """As docs/ops.md says: the viewer with the observer's config sees the
    state of a driver that runs the access-controlled driver.json5, through
    the planner (the observer's client session links to the planner)."""
    if CHROMIUM is None:
        pytest.skip("Chromium is not installed (Debian: apt-get install -y chromium)")
    sockets = socket_dir()
    configs = copy_deploy_configs(tmp_path, sockets)
    stack = start_stack(tmp_path, {k: str(v) for k, v in configs.items()}, sockets)
    port = free_port()
    log = (tmp_path / "viewer.log").open("ab")
    stack.processes["viewer"] = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "transport.viewer",
            "--port",
            str(port),
            "--no-map",
            "--zenoh-config",
            str(tmp_path / "observer.json5"),
            "--connect",
            stack.planner_ep,
        ],
        cwd=tmp_path,
        stdout=log,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        env={**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONPATH": str(REPO)},
    )
    browser = None
    try:
        _wait_viewer(stack)
        browser = Browser(tmp_path / "profile")
        browser.navigate(f"http://127.0.0.1:{port}/")

        def page_text() -> str:
            return str(
                browser.call(
                    "Runtime.evaluate", expression="document.body.innerText", returnByValue=True
                )["result"].get("value", "")
            )

        text = wait_for(
            lambda: "state: idle" in page_text() and page_text(),
            120.0,
            "the driver's state on the page",
            stack,
        )
        shown = re.search(r"q = \[([^\]]*)\] deg", text)
        assert shown is not None, text
        q_deg = [float(v) for v in shown.group(1).split(",")]
        # home, within a tick (0.09 deg): the gravity lead is not a whole tick
        assert np.allclose(q_deg, [0.0, 60.0, -30.0, 30.0, 0.0], atol=0.1), text
    finally:
        if browser is not None:
            browser.close()
        stack.stop_all()
