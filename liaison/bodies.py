"""Central bodies of the paper (Table 1 of AAS 26-685).

All values are those printed in Table 1: gravitational parameter ``mu`` in km^3/s^2,
mean (reference) radius ``radius`` in km, and the unnormalised zonal coefficients
``J2`` and ``J3`` (dimensionless). The paper cites Konopliv et al. (2014, 2018) and the
JPL Small-Body Database for them.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Body:
    """A central body with a zonal gravity field up to degree 3.

    Attributes
    ----------
    name : str
    mu : float, km^3/s^2
    radius : float, km (reference radius of the harmonic expansion)
    J2, J3 : float, dimensionless (unnormalised zonal coefficients)
    """

    name: str
    mu: float
    radius: float
    J2: float
    J3: float


CERES = Body(name="Ceres", mu=62.6284, radius=469.7, J2=0.011851, J3=-4.15241e-5)
VESTA = Body(name="Vesta", mu=17.2883, radius=261.385, J2=0.031779, J3=-3.31055e-3)

BODIES = {"ceres": CERES, "vesta": VESTA}
