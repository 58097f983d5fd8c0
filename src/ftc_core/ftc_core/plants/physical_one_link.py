"""The one-link robot (52) of the compiled loop without the paper's artificial terms: the physics that
mjcf/one_link.xml writes down, so that the two engines can be compared (docs/robot.md). As a plug-in:
`model: ftc_core.plants.physical_one_link:PhysicalOneLink`."""

from __future__ import annotations

import numpy as np

from ftc_core.scheme.models import drift_function
from ftc_core.scheme.plant import OneLinkRobot


@drift_function
def physical_one_link_drift(constants, x, out):
    """f_i of (52) without the paper's artificial terms 0.1 sin x1 and sin(x1 x2 x3): constants[2:] =
    R/T, E/T, Km/W, Q/W."""
    out[0] = 0.0
    out[1] = -constants[2] * x[1] - constants[3] * np.sin(x[0])
    out[2] = -constants[4] * x[1] - constants[5] * x[2]


class PhysicalOneLink(OneLinkRobot):
    """(52) with 0.1 sin x1 and sin(x1 x2 x3) off; the same parameters (inertia, friction, ...)."""

    drift_kernel = physical_one_link_drift
