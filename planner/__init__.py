"""armplan's planner: robot and scene model, kinematics, IK, optimization.

Importing this package is cheap: CasADi, Pinocchio and TOPP-RA load only
with the modules that need them.
"""

import logging

logging.getLogger(__name__).addHandler(logging.NullHandler())
