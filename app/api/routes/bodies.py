"""Gravity-field and alpha maps of a body (the dashboard's body page, paper Figs. 1-2)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, ConfigDict
from pydantic import Field as PydField

from app.api.errors import located_error
from liaison.bodies import CERES, CERES_DAWN, VESTA, VESTA_DAWN, Body
from liaison.catalog import PRESET_NAMES, get_preset
from liaison.fields import SPLIT_MAX, field_maps_sh, kaula_field
from liaison.gravity_checks import MAX_DEGREE, GravityInputError, _field_arrays
from liaison.gravity_data import VESTA20H

router = APIRouter(prefix="/api/bodies", tags=["bodies"])
N_CAP = 201  # points per axis served here (the engine allows up to 401)
ANGLE_DOC = ("the body's rotation angle W = W0 + omega t, deg: the maps are drawn in the inertial frame with the body "
             "turned by W (0: the body-fixed frame)")


def _finite(**kw):
    """A float Query whose NaN and infinity are refused by its own field name."""
    return Query(allow_inf_nan=False, **kw)


BODY_KEYS = ("name", "mu", "radius", "J2", "J3", "C22", "S22", "omega", "W0")
_PAPER = ("The paper's Table 1 as printed (AAS 26-685): unnormalised J2 and J3 at the mean radius; a zonal body "
          "(C22 = S22 = 0) fixed in inertial space.")
_CERES = " Its J2 (0.011851) is Dawn's normalised -C20; the unnormalised J2 is 0.026499 (docs/method.md, \"Values\")."
_VESTA = (" Its J2 (0.031779) and J3 (-3.31055e-3) are VESTA20H's normalised -C20 and -C30; the unnormalised J2 is "
          "0.0711 (docs/method.md, \"Values\"). The presets use them as printed, as unnormalised values.")
_DAWN = ("from Dawn's {sol} ({ref}): GM, the unnormalised coefficients at the fit's {radius:g} km reference radius "
         "and the spin rate{missing} (docs/method.md, \"Values\").")


def _entry(key: str, body: Body, source: str, W0: float = 0.0) -> dict[str, Any]:
    values = {k: getattr(body, k) for k in BODY_KEYS if k != "W0"}
    return {"key": key, "body": {**values, "W0": W0}, "source": source}


def body_list() -> list[dict[str, Any]]:
    """The bodies the body page offers: the paper's two, each preset's body that turns or is
    triaxial (its values and their source in the preset's description), and Dawn's two
    solutions (``None`` where no value is taken from them)."""
    out = [_entry("vesta", VESTA, _PAPER + _VESTA), _entry("ceres", CERES, _PAPER + _CERES)]
    for name in PRESET_NAMES:
        preset = get_preset(name)
        b = preset.body
        if b.C22 or b.S22 or b.omega:
            out.append({"key": name, "body": {"name": f"{b.name} ({name})", **b.model_dump(exclude={"name"})},
                        "source": f"Preset {name}: {preset.description}"})
    out.append(_entry("vesta-dawn", VESTA_DAWN, "Vesta " + _DAWN.format(
        sol="VESTA20H", ref="Konopliv et al. 2014", radius=VESTA_DAWN.radius,
        missing=": J2, J3, C22 and S22 from its coefficient file (normalised there)")))
    out.append(_entry("ceres-dawn", CERES_DAWN, "Ceres " + _DAWN.format(
        sol="CERES18D", ref="Konopliv et al. 2018", radius=CERES_DAWN.radius,
        missing=". J3, C22 and S22 are not given (null): we found no published value we could cite; the body page "
        "draws them as 0 until you enter your own")))
    return out


@router.get("")
def list_bodies() -> list[dict[str, Any]]:
    """Bodies for the field maps: ``[{key, body: {name, mu km^3/s^2, radius km, J2, J3, C22, S22
    (unnormalised, null where not given), omega rad/s, W0 rad}, source}]``."""
    return body_list()


@router.get("/field")
async def body_field(
    mu: Annotated[float, _finite(ge=1e-9, le=1e12, description="km^3/s^2")] = VESTA.mu,
    radius: Annotated[float, _finite(ge=1e-3, le=1e6, description="reference radius, km")] = VESTA.radius,
    J2: Annotated[float, _finite(ge=-1, le=1)] = VESTA.J2,
    J3: Annotated[float, _finite(ge=-1, le=1)] = VESTA.J3,
    plane: Annotated[Literal["xz", "xy", "yz"], Query()] = "xz",
    extent_radii: Annotated[float, _finite(gt=1, le=100, description="half-width in body radii")] = 3.0,
    n: Annotated[int, Query(ge=11, le=N_CAP, description="points per axis")] = 101,
    exaggeration: Annotated[float, _finite(ge=0, le=1e6, description="on non-central terms, g_total")] = 1.0,
    C22: Annotated[float, _finite(ge=-1, le=1, description="degree-2 tesseral C22, unnormalised")] = 0.0,
    S22: Annotated[float, _finite(ge=-1, le=1, description="degree-2 tesseral S22, unnormalised")] = 0.0,
    angle_deg: Annotated[float, _finite(ge=-360, le=360, description=ANGLE_DOC)] = 0.0,
) -> dict[str, Any]:
    """``liaison.fields.field_maps(...)``: |a| maps and alpha fractions on an n x n grid (km, km/s^2);
    with C22 or S22 non-zero also ``g_22``, ``alpha_22`` and ``angle_deg``."""
    from liaison.fields import field_maps

    try:
        return await run_in_threadpool(field_maps, mu, radius, J2, J3, plane=plane, extent_radii=extent_radii,
                                       n=n, exaggeration=exaggeration, C22=C22, S22=S22, angle_deg=angle_deg)
    except ValueError as exc:  # the Query bounds above name their field; this is what they cannot see
        raise RequestValidationError([{"type": "value_error", "loc": ("query",), "msg": str(exc),
                                       "input": None}]) from None


# --- a degree-N field (issue 29, item 5) --------------------------------------------------------

Finite = Annotated[float, PydField(allow_inf_nan=False)]
SH_N_CAP = 151  # grid points per axis for a degree-N field (fields.MAP_BUDGET caps it further at high degree)


class VestaFieldSpec(BaseModel):
    """VESTA20H (liaison.gravity_data) truncated to ``degree``; its GM and 265 km reference radius
    unless the request gives mu."""
    model_config = ConfigDict(extra="forbid")
    kind: Literal["VESTA20H"]
    degree: int = PydField(8, ge=2, le=8, description="degrees 2..8 of the table (its published part here)")


class TableFieldSpec(BaseModel):
    """An inline 4-pi normalised table (the convention of liaison.gravity): Cbar[n][m], Sbar[n][m]."""
    model_config = ConfigDict(extra="forbid")
    kind: Literal["table"]
    C: list[list[Finite]] = PydField(description="(N+1) x (N+1) Cbar[n][m]; C[0][0] the central term (1)")
    S: list[list[Finite]] = PydField(description="(N+1) x (N+1) Sbar[n][m]; S[n][0] = 0")
    radius: Finite | None = PydField(None, gt=0, description="the table's reference radius, km; null: the request's")


class KaulaFieldSpec(BaseModel):
    """A Kaula-rule draw (liaison.fields.kaula_field): every Cbar_nm, Sbar_nm of degrees 2..N is
    K / n^2 times a standard normal from numpy's default_rng(seed)."""
    model_config = ConfigDict(extra="forbid")
    kind: Literal["kaula"]
    K: Finite = PydField(ge=0, le=1, description="sigma_n = K / n^2 (Vesta's degree 2 is about 0.03)")
    degree: int = PydField(ge=2, le=MAX_DEGREE, description=f"N, 2..{MAX_DEGREE}")
    seed: int = PydField(0, ge=0, le=2**63 - 1)


FieldSpec = Annotated[VestaFieldSpec | TableFieldSpec | KaulaFieldSpec, PydField(discriminator="kind")]


class FieldMapsRequest(BaseModel):
    """POST /api/bodies/field-sh: the field and the grid (the arguments of liaison.fields.field_maps_sh)."""
    model_config = ConfigDict(extra="forbid")
    field: FieldSpec
    mu: Finite | None = PydField(None, ge=1e-9, le=1e12, description="km^3/s^2; null: VESTA20H's, else Vesta's")
    radius: Finite | None = PydField(None, ge=1e-3, le=1e6, description="reference and mask radius, km; null: the "
                                     "table's (VESTA20H 265 km; an inline table's radius), else Vesta's")
    plane: Literal["xz", "xy", "yz"] = "xz"
    extent_radii: Finite = PydField(3.0, gt=1, le=100, description="half-width in reference radii (> 1: outside)")
    n: int = PydField(101, ge=11, le=SH_N_CAP, description="points per axis")
    exaggeration: Finite = PydField(1.0, ge=0, le=1e6, description="on the non-central part, g_total")
    angle_deg: Finite = PydField(0.0, ge=-360, le=360, description=ANGLE_DOC)
    split_degree: int = PydField(8, ge=1, le=SPLIT_MAX, description="degrees up to it get their own alpha map")


def _field_tables(req: FieldMapsRequest):
    """(C, S, mu, radius, source) of the request's field; GravityInputError naming C or S."""
    spec = req.field
    if isinstance(spec, VestaFieldSpec):
        C, S = VESTA20H.C[: spec.degree + 1, : spec.degree + 1], VESTA20H.S[: spec.degree + 1, : spec.degree + 1]
        return (C, S, req.mu or VESTA20H.mu, req.radius or VESTA20H.radius,
                f"VESTA20H to degree {spec.degree} (Konopliv et al. 2014; liaison.gravity_data)")
    if isinstance(spec, TableFieldSpec):
        C, S = _field_arrays(spec.C, spec.S)
        return C, S, req.mu or VESTA.mu, spec.radius or req.radius or VESTA.radius, \
            f"inline table of degree {C.shape[0] - 1}"
    C, S = kaula_field(spec.K, spec.degree, spec.seed)
    return C, S, req.mu or VESTA.mu, req.radius or VESTA.radius, \
        f"Kaula draw K = {spec.K:g}, degree {spec.degree}, seed {spec.seed}"


def _maps(req: FieldMapsRequest) -> dict[str, Any]:
    try:
        C, S, mu, radius, source = _field_tables(req)
    except GravityInputError as err:
        raise located_error(("field", err.arg), err.msg) from None
    try:
        out = field_maps_sh(mu, radius, C, S, plane=req.plane, extent_radii=req.extent_radii, n=req.n,
                            exaggeration=req.exaggeration, angle_deg=req.angle_deg, split_degree=req.split_degree)
    except GravityInputError as err:
        raise located_error(("field", err.arg), err.msg) from None
    except ValueError as exc:  # the grid budget names n; the other bounds are the model's
        name = str(exc).split(" ", 1)[0]
        raise located_error((name if name in FieldMapsRequest.model_fields else "field",), str(exc)) from None
    out.update(mu=mu, source=source, field=req.field.model_dump(exclude={"C", "S"}))
    if isinstance(req.field, KaulaFieldSpec):
        out["kaula_K"] = req.field.K
    return out


@router.post("/field-sh")
async def body_field_sh(req: FieldMapsRequest) -> dict[str, Any]:
    """``liaison.fields.field_maps_sh``: a degree-N field's maps (the body page's "degree-N field").

    The body is :class:`FieldMapsRequest`: ``field`` {kind: "VESTA20H", degree} | {kind: "table",
    C, S, radius} | {kind: "kaula", K, degree, seed}, and the grid. Returns the maps (km, km/s^2;
    ``alpha`` and ``g_terms`` per degree, ``terms``, ``spectrum``), with ``mu``, ``source`` and
    ``field``. A bad value is a 422 naming it (``field.table.C``, ``field.kaula.degree``, ``n``...).
    Nothing is stored: a read, so no write token is needed."""
    return await run_in_threadpool(_maps, req)
