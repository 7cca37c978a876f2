"""The top floor: the Zenoh planner service and driver node, their messages
and keys, the live viewer, the demo, and the ``armplan`` command line that
dispatches every subcommand.

May import: scenes, collision, planner, driver.
"""

import logging

logging.getLogger(__name__).addHandler(logging.NullHandler())
