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
from dynamixel_sdk import protocol1_packet_handler as p1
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


def _status_data(rxpacket: list[int], length: int) -> tuple[bytes, int]:
    """The parameters of a status packet, checked against the length asked.

    The SDK slices ``length`` bytes from the first parameter without looking
    at the packet's own LENGTH field, so a status one byte short hands back
    its checksum as data. Here a wrong LENGTH is COMM_RX_CORRUPT.
    """
    if rxpacket[p1.PKT_LENGTH] != length + 2:
        return b"", robotis_def.COMM_RX_CORRUPT
    return bytes(rxpacket[p1.PKT_PARAMETER0 : p1.PKT_PARAMETER0 + length]), robotis_def.COMM_SUCCESS


def read_exact(
    ph: object, port: dynamixel_sdk.PortHandler, dxl_id: int, address: int, length: int
) -> tuple[bytes, int, int]:
    """READ ``length`` bytes, like the SDK's ``readTxRx`` but length-checked.

    Returns:
        (data, COMM result, error byte).
    """
    txpacket = [0] * 8
    txpacket[p1.PKT_ID] = dxl_id
    txpacket[p1.PKT_LENGTH] = 4
    txpacket[p1.PKT_INSTRUCTION] = p1.INST_READ
    txpacket[p1.PKT_PARAMETER0] = address
    txpacket[p1.PKT_PARAMETER0 + 1] = length
    rxpacket, result, error = ph.txRxPacket(port, txpacket)  # type: ignore[attr-defined]
    if result != robotis_def.COMM_SUCCESS:
        return b"", int(result), int(error)
    error = int(rxpacket[p1.PKT_ERROR])
    if error:  # a servo error answers without data: report the error bits
        return b"", robotis_def.COMM_SUCCESS, error
    data, result = _status_data(rxpacket, length)
    return data, result, error


def ping_model(
    ph: object, port: dynamixel_sdk.PortHandler, dxl_id: int
) -> tuple[int, int, int]:
    """PING, then READ the model number (the SDK's ``ping``, length-checked:
    its own indexes a reply too short to hold the model number)."""
    txpacket = [0] * 6
    txpacket[p1.PKT_ID] = dxl_id
    txpacket[p1.PKT_LENGTH] = 2
    txpacket[p1.PKT_INSTRUCTION] = p1.INST_PING
    _, result, error = ph.txRxPacket(port, txpacket)  # type: ignore[attr-defined]
    if result != robotis_def.COMM_SUCCESS:
        return 0, int(result), int(error)
    data, result, error = read_exact(ph, port, dxl_id, 0, 2)
    return (int.from_bytes(data, "little") if data else 0), result, error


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
            while True:  # as the SDK's readRx: skip statuses of other IDs
                rxpacket, result = self.ph.rxPacket(self.port)
                if result != robotis_def.COMM_SUCCESS or rxpacket[p1.PKT_ID] == dxl_id:
                    break
            if result == robotis_def.COMM_SUCCESS:
                # A wrong LENGTH (an error status without data, a short one)
                # would put the checksum among the data: corrupt.
                data, result = _status_data(rxpacket, length)
            if result != robotis_def.COMM_SUCCESS:
                self.failed_id = dxl_id
                return int(result)
            entry[0] = list(data)
            self.errors[dxl_id] = int(rxpacket[p1.PKT_ERROR])
        self.last_result = True
        return robotis_def.COMM_SUCCESS
