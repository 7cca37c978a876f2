"""The servo bus: the MX-28 Protocol 1.0 emulator on a pty, the bus layer on
dynamixel-sdk, the executor that tracks trajectories with Ruckig, and the
calibration procedure.

May import: scenes.
"""

import logging

logging.getLogger(__name__).addHandler(logging.NullHandler())
