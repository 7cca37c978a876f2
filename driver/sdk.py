"""dynamixel-sdk 4.1.0 on Protocol 1.0: its defects and their fixes, in one place.

Facts the driver depends on (each checked by tests/driver/test_bus.py):

* ``GroupBulkRead.txPacket`` calls ``bulkReadTx(port, param, length, False)``
  but ``Protocol1PacketHandler.bulkReadTx`` takes no ``fast_option``: a
  TypeError before any byte is sent. :class:`Protocol1BulkRead` is the one
  place this is worked around; it also keeps each servo's error byte, which
  ``GroupBulkRead.rxPacket`` throws away, and names the first servo that
  did not answer.
* Every reply timeout is ``bytes * tx_time + 2 * LATENCY_TIMER + 2`` [ms],
  with ``LATENCY_TIMER`` read from ``dynamixel_sdk.port_handler`` at each
  call (16 ms by default: 34 ms lost per missing reply). Assigning
  ``dynamixel_sdk.LATENCY_TIMER`` changes nothing; see
  :func:`set_latency_timer`.
* An exception inside the SDK (a vanished port) leaves ``port.is_using``
  True, after which every call returns COMM_PORT_BUSY; the bus reopens the
  port from scratch instead.
* A status packet with an error and no data comes back as data holding its
  checksum byte; check the error byte first, the length after.
"""

from __future__ import annotations

import dynamixel_sdk
import dynamixel_sdk.port_handler
from dynamixel_sdk import robotis_def

__all__ = ["Protocol1BulkRead", "comm_name", "set_latency_timer"]

_COMM_NAMES = {
    value: name
    for name, value in vars(robotis_def).items()
    if name.startswith("COMM_") and isinstance(value, int)
}


def comm_name(code: int) -> str:
    """The SDK's name of a COMM result code (``-3001`` -> ``COMM_RX_TIMEOUT``)."""
    return _COMM_NAMES.get(code, f"COMM_{code}")


def set_latency_timer(ms: float) -> None:
    """Set the SDK's reply-timeout latency term [ms] (process-wide).

    The SDK reads the module global ``dynamixel_sdk.port_handler.LATENCY_TIMER``
    inside ``PortHandler.setPacketTimeout``; the copy made by
    ``from .port_handler import *`` in ``dynamixel_sdk/__init__`` is never read.
    """
    dynamixel_sdk.port_handler.LATENCY_TIMER = ms


class Protocol1BulkRead(dynamixel_sdk.GroupBulkRead):
    """``GroupBulkRead`` fixed for Protocol 1.0 on dynamixel-sdk 4.1.0.

    The one place the SDK's bulk-read defect is worked around: ``txPacket``
    calls ``bulkReadTx`` with the three arguments Protocol 1.0 takes, and
    ``rxPacket`` keeps each servo's error byte (:attr:`errors`) and the ID of
    the first servo that failed to answer (:attr:`failed_id`).
    """

    def __init__(self, port: dynamixel_sdk.PortHandler, ph: object) -> None:
        super().__init__(port, ph)
        self.errors: dict[int, int] = {}
        self.failed_id: int | None = None

    def txPacket(self) -> int:  # noqa: N802 (the SDK's name)
        if not self.data_dict:
            return robotis_def.COMM_NOT_AVAILABLE
        if self.is_param_changed or not self.param:
            self.makeParam()
        # Protocol 1.0: 3 parameter bytes per servo (length, ID, address)
        return int(self.ph.bulkReadTx(self.port, self.param, len(self.data_dict) * 3))

    def rxPacket(self) -> int:  # noqa: N802 (the SDK's name)
        self.last_result = False
        self.failed_id = None
        self.errors = {}
        for dxl_id, entry in self.data_dict.items():
            length = entry[2]
            data, result, error = self.ph.readRx(self.port, dxl_id, length)
            if result == robotis_def.COMM_SUCCESS and len(data) < length:
                result = robotis_def.COMM_RX_CORRUPT  # an error status without data
            if result != robotis_def.COMM_SUCCESS:
                self.failed_id = dxl_id
                return int(result)
            entry[0] = data
            self.errors[dxl_id] = error
        self.last_result = True
        return robotis_def.COMM_SUCCESS
