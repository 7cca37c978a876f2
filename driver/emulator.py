"""MX-28 Protocol 1.0 servos on a pseudo-terminal, for the real SDK to talk to.

:class:`PtyEmulator` opens a pty in raw mode, frames what the driver writes
to the slave side and answers through :class:`~driver.bus_model.BusModel`.
It runs in a thread (``start()``) or in the calling thread (``run()``).
:class:`~driver.emulator_process.EmulatorProcess` runs one in a child
process so that its timing does not share a GIL with the driver under test;
both have the same control API (counters, fault injection, the port
vanishing and coming back).

Wire time is emulated: at 1 Mbps a byte takes 10 us, the bus is half duplex,
and a reply leaves after the servo's return delay, so cycle times measured
through the pty are close to a real bus's.
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import select
import threading
import time
import tty
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

from driver.bus_model import BusModel
from driver.gravity_world import ArmGravity, GravityConfig
from driver.protocol1 import PacketParser
from driver.servo_model import MotionModel
from driver.table_world import TableWorld, WorldModel
from scenes import DEFAULT_ROBOT

__all__ = ["ControlChannel", "EmulatorConfig", "EmulatorControl", "PtyEmulator"]

log = logging.getLogger(__name__)

PARTIAL_PACKET_TIMEOUT_S = 0.05
"""A packet still incomplete after this long is dropped, as a servo does."""

_PORT_CALLS = ("vanish", "reappear", "set_adapter_latency")
_MODEL_CALLS_WITH_TIME = ("registers", "state", "move_to")


@dataclass(frozen=True)
class EmulatorConfig:
    """What to emulate.

    Attributes:
        positions: Servo ID -> present position at power-on [tick].
        link: A symlink kept pointing at the current pty (like a udev rule
            for /dev/ttyUSB0); it disappears when the port vanishes.
        baud_rate: Wire speed used for the emulated wire time [bit/s].
        wire_time: Delay replies by the time their bytes take on the wire.
        baud_code: Baud Rate register of every servo.
        motion: Physical constants of the servos.
        adapter_latency_s: Extra delay before a reply reaches the host [s],
            as a USB-serial adapter adds (FTDI: its latency timer, 16 ms by
            default, 1 ms as usually set for Dynamixel buses). 0 in tests.
        world: The table and its totems, for the gripper to close on
            (None: the fingers always close freely).
        gravity: The arm's own masses, whose weight the joint servos hold
            (default: the lab robot file's; None: no gravity, every servo
            reaches its goal exactly).
    """

    positions: Mapping[int, int] = field(default_factory=lambda: {i: 2048 for i in range(1, 7)})
    link: str | None = None
    baud_rate: int = 1_000_000
    wire_time: bool = True
    baud_code: int = 1
    motion: MotionModel = field(default_factory=MotionModel)
    adapter_latency_s: float = 0.0
    world: TableWorld | None = None
    gravity: GravityConfig | None = field(
        default_factory=lambda: GravityConfig(str(DEFAULT_ROBOT)))


class ControlChannel(Protocol):
    """A source of control calls ``{"call": name, "args": [...]}`` and a sink
    for their answers ``{"ok": value}`` or ``{"error": text}``."""

    def fileno(self) -> int: ...

    def receive(self) -> list[dict[str, Any]] | None: ...

    def send(self, message: dict[str, Any]) -> None: ...


class EmulatorControl:
    """Control API shared by the in-thread and the child-process emulator."""

    path: str
    """Device path to open: the link when there is one, else the pty slave."""

    def _call(self, name: str, *args: Any) -> Any:
        raise NotImplementedError

    def counts(self) -> dict[str, int]:
        """Packets seen by instruction (``ping``, ``read``, ``write``,
        ``reg_write``, ``action``, ``reset``, ``sync_write``, ``bulk_read``,
        ``unknown``, ``bad_checksum``) and totals (``packets``, ``replies``,
        ``collisions``, ``bytes_in``, ``bytes_out``)."""
        return dict(self._call("counts"))

    def reset_counts(self) -> None:
        """Zero the counters and the instruction log."""
        self._call("reset_counts")

    def instruction_log(self) -> list[tuple[float, str, int]]:
        """Recent instructions as (monotonic time [s], name, ID)."""
        return [tuple(x) for x in self._call("instruction_log")]  # type: ignore[misc]

    def world_state(self) -> dict[str, Any] | None:
        """The emulated table: totems standing ``[x, y, radius, height]`` and
        the one held (None without a world)."""
        return self._call("world_state")  # type: ignore[no-any-return]

    def registers(self, servo_id: int) -> dict[str, int]:
        """All named registers of a servo, as it would report them now."""
        return dict(self._call("registers", servo_id))

    def state(self, servo_id: int) -> dict[str, Any]:
        """Registers plus continuous position/velocity and injected faults."""
        return dict(self._call("state", servo_id))

    def move_to(self, servo_id: int, tick: float) -> None:
        """Push a horn to another position."""
        self._call("move_to", servo_id, tick)

    def poke(self, servo_id: int, register_name: str, value: int) -> None:
        """Set any register, read-only ones included."""
        self._call("poke", servo_id, register_name, value)

    def set_silent(self, servo_id: int, silent: bool = True) -> None:
        """Fault: the servo stops answering (and hearing) anything."""
        self._call("set_silent", servo_id, silent)

    def cut_power(self, servo_ids: list[int]) -> None:
        """Fault: a pulled cable or a power dip: these servos answer nothing
        and go limp (torque off)."""
        self._call("cut_power", list(servo_ids))

    def restore_power(self, servo_ids: list[int]) -> None:
        """Power back: they answer again, torque off, as an MX-28 boots."""
        self._call("restore_power", list(servo_ids))

    def corrupt_replies(self, servo_id: int, count: int = 1) -> None:
        """Fault: the next ``count`` replies (-1: all) get a wrong checksum."""
        self._call("corrupt_replies", servo_id, count)

    def hold_object(self, servo_id: int, width_tick: float | None) -> None:
        """An object held between the gripper's fingers by hand, where they
        stop closing (tick; None: taken away)."""
        self._call("hold_object", servo_id, width_tick)

    def set_overload(self, servo_id: int, overload: bool = True) -> None:
        """Fault: overload error bit (the servo's shutdown cuts its torque)."""
        self._call("set_overload", servo_id, overload)

    def set_temperature(self, servo_id: int, celsius: float) -> None:
        """Present temperature; above the limit (80 C) sets the overheat bit."""
        self._call("set_temperature", servo_id, celsius)

    def set_voltage(self, servo_id: int, volts: float) -> None:
        """Supply voltage; outside the limits sets the input voltage bit."""
        self._call("set_voltage", servo_id, volts)

    def clear_faults(self, servo_ids: list[int] | None = None) -> None:
        """Remove injected faults (every servo when None)."""
        self._call("clear_faults", servo_ids)

    def set_adapter_latency(self, seconds: float) -> None:
        """Delay every reply by ``seconds`` from now on, as a slow USB adapter
        or a loaded PC does (see ``EmulatorConfig.adapter_latency_s``)."""
        self._call("set_adapter_latency", float(seconds))

    def vanish(self) -> None:
        """The port disappears: the pty is closed and the link removed."""
        self._call("vanish")

    def reappear(self) -> str:
        """The port comes back on a new pty; returns its slave path."""
        return str(self._call("reappear"))


class PtyEmulator(EmulatorControl):
    """The emulated bus behind a pty.

    Args:
        config: What to emulate.
        clock: Monotonic clock [s].
    """

    def __init__(
        self, config: EmulatorConfig | None = None, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.config = config or EmulatorConfig()
        self._clock = clock
        self.model = BusModel(
            self.config.positions, clock(), self.config.baud_code, self.config.motion,
            None if self.config.world is None else WorldModel(self.config.world),
            None if self.config.gravity is None else ArmGravity(self.config.gravity),
        )
        self._lock = threading.RLock()
        self._master: int | None = None
        self._slave: int | None = None
        self.pts_path = ""
        self._parser = PacketParser()
        self._last_rx_s = 0.0
        self._wire_free_s = 0.0
        self._byte_s = 10.0 / self.config.baud_rate
        self._wake_r, self._wake_w = os.pipe()
        self._requests: queue.Queue[tuple[str, tuple[Any, ...], queue.Queue[Any]]] = queue.Queue()
        self._thread: threading.Thread | None = None
        self._loop_thread_id: int | None = None
        self._running = False
        self._open_pty()

    @property
    def path(self) -> str:  # type: ignore[override]
        return self.config.link or self.pts_path

    # -- pty ------------------------------------------------------------

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        # raw: no echo, no line discipline, 8 bits through
        tty.setraw(slave)
        tty.setraw(master)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.pts_path = os.ttyname(slave)
        self._parser.clear()
        if self.config.link:
            link = Path(self.config.link)
            tmp = link.with_name(link.name + ".new")
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            tmp.symlink_to(self.pts_path)
            tmp.replace(link)
        log.info(
            "emulator on %s%s",
            self.pts_path,
            f" (link {self.config.link})" if self.config.link else "",
        )

    def _close_pty(self) -> None:
        if self.config.link:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.config.link)
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None

    def _vanish(self) -> None:
        if self._master is not None:
            log.info("emulator: port %s vanishes", self.pts_path)
            self._close_pty()

    def _set_adapter_latency(self, seconds: float) -> None:
        if not seconds >= 0.0:
            raise ValueError(f"adapter latency must be >= 0 s, got {seconds}")
        self.config = replace(self.config, adapter_latency_s=seconds)

    def _reappear(self) -> str:
        if self._master is None:
            self._open_pty()
        return self.pts_path

    # -- control --------------------------------------------------------

    def _call(self, name: str, *args: Any) -> Any:
        in_loop = threading.get_ident() == self._loop_thread_id
        if name in _PORT_CALLS and self._running and not in_loop:
            reply: queue.Queue[Any] = queue.Queue()
            self._requests.put((name, args, reply))
            os.write(self._wake_w, b"x")
            outcome, value = reply.get(timeout=5.0)
            if outcome == "error":
                raise value
            return value
        with self._lock:
            if name in _PORT_CALLS:
                return getattr(self, f"_{name}")(*args)
            if name in _MODEL_CALLS_WITH_TIME:
                return getattr(self.model, name)(*args, self._clock())
            return getattr(self.model, name)(*args)

    # -- serving --------------------------------------------------------

    def start(self) -> PtyEmulator:
        """Serve in a daemon thread; returns self."""
        self._running = True
        self._thread = threading.Thread(target=self._serve, name="mx28-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving and close the pty (idempotent)."""
        self._running = False
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        self._thread = None
        self._close_pty()
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)
        self._wake_r = self._wake_w = -1

    def __enter__(self) -> PtyEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _serve(self) -> None:
        self._running = True
        self.run()

    def request_stop(self) -> None:
        """Ask :meth:`run` to return (safe from a signal handler)."""
        self._running = False
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")

    def run(self, control: ControlChannel | None = None) -> None:
        """Answer packets until :meth:`stop` (or until ``control`` closes).

        Args:
            control: Where control calls come from (the JSON lines of
                :class:`~driver.emulator_process.EmulatorProcess`).
        """
        self._running = True
        self._loop_thread_id = threading.get_ident()
        try:
            while self._running:
                fds: list[int] = [self._wake_r]
                if self._master is not None:
                    fds.append(self._master)
                if control is not None:
                    fds.append(control.fileno())
                ready, _, _ = select.select(fds, [], [], 0.1)
                if self._wake_r in ready:
                    with contextlib.suppress(BlockingIOError):
                        os.read(self._wake_r, 64)
                    self._serve_requests()
                if self._master is not None and self._master in ready:
                    self._receive()
                if (
                    control is not None
                    and control.fileno() in ready
                    and not self._serve_control(control)
                ):
                    break
        finally:
            self._loop_thread_id = None

    def _serve_requests(self) -> None:
        while True:
            try:
                name, args, reply = self._requests.get_nowait()
            except queue.Empty:
                return
            try:
                reply.put(("ok", self._call(name, *args)))
            except Exception as error:  # handed back to the caller's thread
                reply.put(("error", error))

    def _serve_control(self, control: ControlChannel) -> bool:
        messages = control.receive()
        if messages is None:
            return False  # the parent is gone
        for message in messages:
            name, args = message["call"], message.get("args", [])
            if name == "stop":
                control.send({"ok": None})
                return False
            try:
                control.send({"ok": self._call(name, *args)})
            except Exception as error:  # reported to the parent, which raises
                control.send({"error": f"{type(error).__name__}: {error}"})
        return True

    def _receive(self) -> None:
        if self._master is None:
            return
        try:
            data = os.read(self._master, 4096)
        except BlockingIOError:
            return
        except OSError:  # EIO: nobody holds the slave (we do; so rarely)
            return
        now = self._clock()
        if self._parser.pending and now - self._last_rx_s > PARTIAL_PACKET_TIMEOUT_S:
            self._parser.clear()
        self._last_rx_s = now
        packets = self._parser.feed(data)
        for index, packet in enumerate(packets):
            # the packet has fully arrived once its bytes have crossed the wire
            end_rx = max(now, self._wire_free_s) + packet.size * self._byte_s
            with self._lock:
                replies = self.model.handle(packet, end_rx if self.config.wire_time else now)
            t = end_rx
            for k, (reply, delay_s) in enumerate(replies):
                t += delay_s + len(reply) * self._byte_s
                if self.config.wire_time:
                    _sleep_until(t + self.config.adapter_latency_s, self._clock)
                if index < len(packets) - 1 or self._parser.pending or self._host_talking():
                    # the host did not wait for this reply (it timed out and
                    # sent more): on a half-duplex bus the two collide
                    with self._lock:
                        self.model.collided(replies[k:])
                    break
                self._write(reply)
            self._wire_free_s = t

    def _host_talking(self) -> bool:
        """Bytes from the host are waiting (it has moved on)."""
        if self._master is None:
            return False
        ready, _, _ = select.select([self._master], [], [], 0)
        return bool(ready)

    def _write(self, data: bytes) -> None:
        if self._master is None:
            return
        view = memoryview(data)
        deadline = self._clock() + 0.5
        while view and self._clock() < deadline:
            try:
                written = os.write(self._master, view)
            except BlockingIOError:
                time.sleep(0.0005)  # nobody is reading: the driver lags
                continue
            except OSError:
                return
            view = view[written:]


def _sleep_until(deadline_s: float, clock: Callable[[], float]) -> None:
    """Sleep coarsely, then spin the last fraction of a millisecond."""
    while True:
        left = deadline_s - clock()
        if left <= 0.0:
            return
        if left > 0.0006:
            time.sleep(left - 0.0004)
