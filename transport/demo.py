"""``armplan demo``: the whole product on one machine, no hardware.

Starts the servo emulator with the driver, and the planner service, as
separate OS processes talking Zenoh over loopback; asks the planner, as any
client would (plain JSON over Zenoh), for the lab report's task: pick the
totem at (2, 2), place it at (9, 9), return home, and execute it; follows
the driver's state while the emulated arm moves; prints what happened and
writes the plots; then shuts everything down.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from scenes.trajectory import Trajectory
from transport.config import SessionSettings, open_session
from transport.keys import Keys

__all__ = ["DemoFailed", "run_demo"]

log = logging.getLogger(__name__)

PICK, PLACE = (2, 2), (9, 9)


class DemoFailed(RuntimeError):
    pass


@dataclass
class _Process:
    name: str
    popen: subprocess.Popen[bytes]

    def stop(self, timeout_s: float = 10.0) -> int:
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGINT)
            try:
                self.popen.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(5.0)
        return int(self.popen.returncode)


def _fresh(path: Path) -> Path:
    path.unlink(missing_ok=True)
    return path


def _spawn(name: str, args: list[str], log_dir: Path) -> _Process:
    out = (log_dir / f"{name}.log").open("wb")
    popen = subprocess.Popen(
        [sys.executable, "-m", "transport.cli", *args],
        stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    return _Process(name, popen)


def run_demo(out_dir: str | Path = "out/demo", timeout_s: float = 120.0) -> dict[str, Any]:
    """Run the demo; returns its figures (also written to ``summary.json``).

    Raises:
        DemoFailed: A process did not come up, or the task did not complete.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    # Private Unix sockets in a 0700 directory of the demo's own: only this
    # account reaches them, and a planner or driver already serving this
    # account's default sockets is left alone.
    sockets = Path(tempfile.mkdtemp(prefix="armplan-demo-"))
    planner_ep = f"unixsock-stream/{sockets / 'planner.sock'}"
    driver_ep = f"unixsock-stream/{sockets / 'driver.sock'}"
    keys = Keys.for_robot("mx28_arm")
    launched = time.monotonic()
    processes = [
        # The driver's own --sim defaults: the emulator shares the cores.
        _spawn("driver", ["driver", "--sim", "--listen", driver_ep], out),
        # The demo's table is the scene file's every run: a world of its own.
        _spawn("planner", ["serve", "--listen", planner_ep, "--connect", driver_ep,
                           "--world-file", str(_fresh(out / "world.json"))], out),
    ]
    session = open_session(SessionSettings(connect=[planner_ep, driver_ep]))
    states: list[tuple[float, dict[str, Any]]] = []
    lock = threading.Lock()

    def on_state(sample: Any) -> None:
        with lock:
            states.append((time.monotonic(), json.loads(sample.payload.to_bytes())))

    subscriber = session.declare_subscriber(keys.state, on_state)
    try:
        _wait_alive(session, keys, processes, timeout_s=60.0)
        ready_s = time.monotonic() - launched
        request = {"version": 1, "from": "home", "pick": list(PICK), "place": list(PLACE),
                   "execute": True, "id": "demo"}
        for attempt in range(3):
            _wait_idle(states, lock, time.monotonic() + 30.0)
            started = time.monotonic()
            replies = list(session.get(keys.command_plan, payload=json.dumps(request),
                                       timeout=timeout_s))
            plan_s = time.monotonic() - started
            if not replies or replies[0].ok is None:
                error = replies[0].err.payload.to_string() if replies else "no reply"
                raise DemoFailed(f"the planner refused the task: {error}")
            reply = json.loads(replies[0].ok.payload.to_bytes())
            execution = reply.get("execution", {})
            if execution.get("accepted"):
                break
            code = execution.get("error", {}).get("code")
            # A bus fault (a late reply on a loaded machine) recovers by itself:
            # wait for the driver to be idle again and ask once more.
            if code != "driver_not_ready" or attempt == 2:
                raise DemoFailed(f"the driver refused the trajectory: {execution}")
            log.warning("driver not ready (%s), retrying", execution["error"]["message"])
        trajectory = Trajectory.from_json(reply["trajectory"])
        trajectory_id = execution["trajectory_id"]
        deadline = time.monotonic() + execution["expected_s"] + 15.0
        final = _wait_done(states, lock, trajectory_id, deadline)
        with lock:
            samples = list(states)
    finally:
        subscriber.undeclare()
        session.close()
        codes = {p.name: p.stop() for p in processes}
        shutil.rmtree(sockets, ignore_errors=True)
    tracking = _tracking_error(trajectory, samples, trajectory_id)
    q_final = np.array(final["q_rad"])
    summary = {
        "task": {"pick": list(PICK), "place": list(PLACE)},
        "ready_s": ready_s,
        "plan_s": plan_s,
        "planner_timing_ms": trajectory.timing_ms,
        "motion_s": trajectory.duration_s,
        "min_clearance_m": trajectory.min_clearance_m,
        "clearance": trajectory.clearance,
        "tracking_error_max_rad": tracking,
        "final_error_rad": float(np.max(np.abs(q_final - trajectory.q[-1]))),
        "states_received": len(samples),
        "exit_codes": codes,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    (out / "trajectory.json").write_text(json.dumps(trajectory.to_json()) + "\n")
    _plots(trajectory, samples, trajectory_id, out)
    return summary


def _wait_alive(session: Any, keys: Keys, processes: list[_Process], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for process in processes:
            if process.popen.poll() is not None:
                raise DemoFailed(f"{process.name} exited with {process.popen.returncode}")
        alive = {str(r.ok.key_expr) for r in session.liveliness().get(keys.alive_any, timeout=1.0)
                 if r.ok is not None}
        if {keys.alive_planner, keys.alive_driver} <= alive:
            return
        time.sleep(0.2)
    raise DemoFailed("the planner and the driver did not come up in time")


def _wait_idle(states, lock, deadline: float) -> None:  # type: ignore[no-untyped-def]
    while time.monotonic() < deadline:
        with lock:
            last = states[-1][1] if states else None
        if last is not None and last.get("status") == "idle":
            return
        time.sleep(0.05)
    raise DemoFailed("the driver did not become idle")


def _wait_done(states, lock, trajectory_id: int, deadline: float) -> dict[str, Any]:  # type: ignore[no-untyped-def]
    while time.monotonic() < deadline:
        with lock:
            last = states[-1][1] if states else None
        if last is not None:
            if last.get("status") == "fault":
                raise DemoFailed(f"the driver faulted: {last.get('fault')}")
            if last.get("status") == "idle" and last.get("last_trajectory_id") == trajectory_id:
                return last
        time.sleep(0.05)
    raise DemoFailed("the motion did not finish in time")


def _tracking_error(trajectory: Trajectory, samples, trajectory_id: int) -> float:  # type: ignore[no-untyped-def]
    """Largest |q_present - q_plan(progress)| over the run [rad]."""
    worst = 0.0
    for _, state in samples:
        if state.get("trajectory_id") != trajectory_id or state.get("progress_s") is None:
            continue
        progress = float(state["progress_s"])
        planned = np.array([np.interp(progress, trajectory.t, trajectory.q[:, j])
                            for j in range(trajectory.dof)])
        worst = max(worst, float(np.max(np.abs(np.array(state["q_rad"]) - planned))))
    return worst


def _plots(trajectory: Trajectory, samples, trajectory_id: int, out: Path) -> None:  # type: ignore[no-untyped-def]
    from planner.plots import plot_tracking, plot_trajectory
    from scenes import DEFAULT_ROBOT
    from scenes.model import load_robot

    robot = load_robot(DEFAULT_ROBOT)
    plot_trajectory(robot, trajectory, out / "trajectory.png")
    from planner.plots import plot_top_view
    from planner.workspace import ik_map
    from scenes import DEFAULT_SCENE
    from scenes.scene import load_scene

    scene = load_scene(DEFAULT_SCENE)
    plot_top_view(scene, ik_map(scene), trajectory, out / "top.png")
    run = [(s["progress_s"], s["q_rad"]) for _, s in samples
           if s.get("trajectory_id") == trajectory_id and s.get("progress_s") is not None]
    if run:
        progress = np.array([r[0] for r in run])
        q = np.array([r[1] for r in run])
        plot_tracking(robot, trajectory, progress, q, out / "tracking.png")


def main(argv: list[str]) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="armplan demo", description=__doc__.split("\n")[0])
    parser.add_argument("--out", default="out/demo", help="where the plots and logs go")
    parser.add_argument("--timeout", type=float, default=120.0)
    args = parser.parse_args(argv)
    try:
        summary = run_demo(args.out, args.timeout)
    except DemoFailed as error:
        print(f"armplan demo: failed: {error} (logs in {args.out})", file=sys.stderr)
        return 1
    timing = summary["planner_timing_ms"]
    print("armplan demo: pick (2,2) -> place (9,9) -> home, on the emulated bus")
    print(f"  start-up              {summary['ready_s']:8.2f} s    (driver and planner ready: "
          "NLPs loaded, one plan made)")
    print(f"  plan (over Zenoh)     {summary['plan_s'] * 1e3:8.0f} ms   "
          f"(ik {timing.get('ik', 0):.0f}, optimize {timing.get('optimize', 0):.0f}, "
          f"check {timing.get('check', 0):.0f}, parameterize {timing.get('parameterize', 0):.0f})")
    print(f"  motion                {summary['motion_s']:8.2f} s")
    for kind, label in (("world", "to the world"), ("self", "in the arm")):
        place = summary["clearance"].get(kind)
        if place:
            print(f"  clearance {label:<12}{place['distance_m'] * 1e3:6.1f} mm   "
                  f"({place['link']}-{place['object']} at {place['t_s']:.2f} s)")
    print(f"  tracking error (max)  {summary['tracking_error_max_rad']:8.4f} rad")
    print(f"  final error           {summary['final_error_rad']:8.4f} rad")
    print(f"  plots and logs in     {args.out}/")
    return 0
