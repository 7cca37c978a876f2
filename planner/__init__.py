"""The planner: closed-form IK, the CasADi/IPOPT trajectory optimization,
TOPP-RA/Ruckig timing, pick-and-place planning, batch plans and workspace
maps, the URDF export and the plots.

Importing this package is cheap: CasADi, Pinocchio and TOPP-RA load only
with the modules that need them.

May import: scenes, collision.
"""

import logging

logging.getLogger(__name__).addHandler(logging.NullHandler())
