"""Gravity-field and alpha maps of a body (the dashboard's body page, paper Figs. 1-2)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError

from liaison.bodies import VESTA

router = APIRouter(prefix="/api/bodies", tags=["bodies"])
N_CAP = 201  # points per axis served here (the engine allows up to 401)


@router.get("/field")
async def body_field(
    mu: Annotated[float, Query(ge=1e-9, le=1e12, description="km^3/s^2")] = VESTA.mu,
    radius: Annotated[float, Query(ge=1e-3, le=1e6, description="reference radius, km")] = VESTA.radius,
    J2: Annotated[float, Query(ge=-1, le=1)] = VESTA.J2,
    J3: Annotated[float, Query(ge=-1, le=1)] = VESTA.J3,
    plane: Annotated[Literal["xz", "xy", "yz"], Query()] = "xz",
    extent_radii: Annotated[float, Query(gt=1, le=100, description="half-width in body radii")] = 3.0,
    n: Annotated[int, Query(ge=11, le=N_CAP, description="points per axis")] = 101,
    exaggeration: Annotated[float, Query(ge=0, le=1e6, description="factor on J2, J3 in g_total")] = 1.0,
) -> dict[str, Any]:
    """``liaison.fields.field_maps(...)``: |a| maps and alpha fractions on an n x n grid (km, km/s^2)."""
    from liaison.fields import field_maps

    try:
        return await run_in_threadpool(field_maps, mu, radius, J2, J3, plane=plane, extent_radii=extent_radii,
                                       n=n, exaggeration=exaggeration)
    except ValueError as exc:  # the Query bounds above name their field; this is what they cannot see
        raise RequestValidationError([{"type": "value_error", "loc": ("query",), "msg": str(exc),
                                       "input": None}]) from None
