"""The validated scenario model and the paper's presets (Tables 1 and 2 of AAS 26-685).

A :class:`Scenario` holds everything one Monte Carlo study needs: the body, both
orbits, the initial covariance P0, the process-noise spectral density, the measurement
noise R, the UKF parameters, the MMAE grids and Psi threshold, the duration, what the
simulated truth draws from where it differs from the filters' model (``truth``: which
coefficients it contains, the zonal J2, J3 and, for a rotating body, the tesseral C22, S22;
its own measurement noise, a range bias, a GM offset) and which coefficients are estimated (``estimator.estimate``: by default the grid's J2, J3;
coefficients off the grid, C22 and S22 among them, with a prior in ``estimator.priors``),
the trial count and the seed. Every field has a unit and a default; bad values raise a pydantic
``ValidationError`` naming the field.

How the paper's Table 2 is read
-------------------------------
The table prints variances as ``3(0.2)^2 km^2``. We read the leading factor as a
multiplier on the variance, the same way for every entry, so that each cell is one
per-axis variance:

* P0 position: 3 * 0.2^2 = 0.12 km^2 per axis (sigma 0.346 km per axis);
* P0 velocity: 3 * (0.05e-3)^2 = 7.5e-9 km^2/s^2 per axis (sigma 0.0866 m/s);
* R range: 0.1 * 0.01^2 = 1e-5 km^2 (sigma 3.16 m);
* R range-rate: 0.1 * 0.001^2 = 1e-7 km^2/s^2 (sigma 0.316 m/s);
* Q spectral density: (1e-12)^2 = 1e-24 km^2/s^3 (the table's unit is km^2/s^4, a
  spectral density of acceleration is (km/s^2)^2 per Hz).

The other reading of the P0 cell, "a 3-axis total of 3 sigma^2", would give 0.2 km
per axis; a scenario file can set it. ``liaison crlb`` shows what either choice does
to the information content.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import numpy as np
from pydantic import (AfterValidator, BaseModel, BeforeValidator, ConfigDict, Discriminator, Field, Tag,
                      field_validator, model_serializer, model_validator)

from liaison.bodies import VESTA
from liaison.errors import ScenarioError, located as _located
from liaison.orbits import orbital_period
from liaison.upgrade import upgrade_scenario


def _plain_text(multiline: bool):
    """A validator refusing control characters (NUL and the like; tab and newlines too unless
    ``multiline``): names end up in file names, HTTP headers, logs and NetCDF attributes."""
    allowed = {"\t", "\n", "\r"} if multiline else set()

    def check(v: str) -> str:
        for i, ch in enumerate(v):
            if (ord(ch) < 32 or 127 <= ord(ch) < 160) and ch not in allowed:
                raise ValueError(f"contains the control character {ch!r} at position {i}; use plain text")
        return v

    return AfterValidator(check)


Name = Annotated[str, _plain_text(multiline=False)]
Text = Annotated[str, _plain_text(multiline=True)]

COEFFICIENTS = ("J2", "J3")  # the zonal coefficients: the ones a bank grid can hold
TESSERAL = ("C22", "S22")  # degree-2 tesseral terms: estimated in the augmented state only (issue 12)
TRUTH_COEFFICIENTS = COEFFICIENTS + TESSERAL  # what the truth model can contain
ESTIMABLE = TRUTH_COEFFICIENTS  # what estimator.estimate can list (canonical order)




def _not_bool(v):
    if isinstance(v, bool):
        raise ValueError("must be a whole number, not true or false")
    return v


WholeNumber = Annotated[int, BeforeValidator(_not_bool)]  # an int; JSON true/false is refused, not read as 1/0


def _finite(v: float) -> float:
    if v is None or not math.isfinite(v):
        raise ValueError("must be a finite number (not NaN or infinity)")
    return v


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, validate_assignment=True)


class BodySpec(_Strict):
    """Central body. ``mu`` km^3/s^2, ``radius`` km, the true unnormalised ``J2``/``J3``
    and tesseral ``C22``/``S22`` at that reference radius, and the spin about +z.

    The orbits' frame is inertial, with z along the spin axis; the body-fixed frame's
    prime meridian is at theta(t) = W0 + omega t from its x axis. The defaults (C22 = S22
    = omega = W0 = 0) are the paper's body, a zonal field (which no rotation changes).
    """

    name: Name = Field("Vesta", min_length=1, max_length=64)
    mu: float = Field(VESTA.mu, gt=0, description="gravitational parameter, km^3/s^2")
    radius: float = Field(VESTA.radius, gt=0, description="reference radius of the coefficients, km")
    J2: float = Field(VESTA.J2, ge=-1, le=1, description="true J2, unnormalised (used by the truth model); "
                      "|J2| <= 1 (Vesta 0.032, the most oblate known bodies about 0.1)")
    J3: float = Field(VESTA.J3, ge=-1, le=1, description="true J3, unnormalised (used by the truth model); |J3| <= 1")
    C22: float = Field(0.0, ge=-1, le=1, description="true degree-2 tesseral C22, unnormalised, at `radius` "
                       "(used by the truth model when truth.coefficients lists it)")
    S22: float = Field(0.0, ge=-1, le=1, description="true degree-2 tesseral S22, unnormalised, at `radius` "
                       "(used by the truth model when truth.coefficients lists it)")
    omega: float = Field(0.0, ge=-0.01, le=0.01, description="spin rate about +z, rad/s (Vesta: 3.267e-4, a "
                         "5.342 h period); turns the C22/S22 field, the zonal one is symmetric")
    W0: float = Field(0.0, ge=-2 * math.pi, le=2 * math.pi, description="prime-meridian angle of the body-fixed "
                      "frame from the inertial x axis at t = 0, rad")


class OrbitSpec(_Strict):
    """Classical elements of one spacecraft. Angles in degrees, ``a`` in km."""

    a: float = Field(gt=0, description="semi-major axis, km")
    e: float = Field(ge=0, lt=1, description="eccentricity, 0 <= e < 1")
    i: float = Field(ge=0, le=180, description="inclination, deg")
    raan: float = Field(0.0, ge=-360, le=360, description="right ascension of the ascending node, deg")
    argp: float = Field(0.0, ge=-360, le=360, description="argument of periapsis, deg")
    true_anomaly: float | None = Field(
        None, ge=-360, le=360,
        description="initial true anomaly, deg; null draws it uniformly in [0, 359] deg per trial",
    )


class InitialCovarianceSpec(_Strict):
    """Diagonal P0, per axis, identical for both spacecraft."""

    position_variance: float = Field(3 * 0.2**2, gt=0, description="km^2 per axis")
    velocity_variance: float = Field(3 * (0.05e-3) ** 2, gt=0, description="km^2/s^2 per axis")


class MeasurementNoiseSpec(_Strict):
    """R = diag(range_variance, range_rate_variance)."""

    range_variance: float = Field(0.1 * 0.01**2, ge=1e-24, description="km^2 (at least 1e-24: sigma 1 nm)")
    range_rate_variance: float = Field(0.1 * 0.001**2, ge=1e-24, description="km^2/s^2 (at least 1e-24: sigma 1 nm/s)")


RANGE_BIAS_MAX = 1000.0  # km: far beyond any range bias of a real link (ranges here are 10-1000 km)
GM_OFFSET_MAX = 0.5  # relative: far beyond the GM uncertainty of any visited body (1e-4 to a few percent)
INITIAL_ERROR_SCALE_MAX = 100.0  # truth.initial_error_scale: a hundred P0 sigmas is far past any filter's basin


FIELD_SETS = ("VESTA20H",)  # published tables a truth field can name (liaison.gravity_data)
ESTIMATE_DEGREE_LIMIT = 8  # estimator.estimate_degree's highest degree (liaison.shfield.DEGREE_LIMIT)
POWER_LAW_K_MAX = 1.0  # sigma_n = K / n^2 of normalised coefficients: Vesta's degree 2 is 0.03, so 1 is far beyond
NAMED_ENTRIES = {"J2": ("C", 2, 0), "J3": ("C", 3, 0), "C22": ("C", 2, 2), "S22": ("S", 2, 2)}  # table entries


class FieldTableSpec(_Strict):
    """An inline truth field: 4-pi normalised Cbar[n, m], Sbar[n, m] (m <= n, no Condon-Shortley
    phase, the convention of :mod:`liaison.gravity`), at the reference radius ``radius``."""

    C: list[list[float]] = Field(description="(N+1) x (N+1) table of Cbar[n][m], 4-pi normalised; C[0][0] is the "
                                 "central term (1); entries above the diagonal are 0")
    S: list[list[float]] = Field(description="(N+1) x (N+1) table of Sbar[n][m], the same shape as C; S[n][0] = 0")
    radius: float | None = Field(None, gt=0, description="reference radius of the table, km; null: body.radius")


def _field_kind(v) -> str:
    return "name" if isinstance(v, str) else "table"


FieldCoefficients = Annotated[Annotated[Literal["VESTA20H"], Tag("name")] | Annotated[FieldTableSpec, Tag("table")],
                              Discriminator(_field_kind)]


class PowerLawSpec(_Strict):
    """Kaula-type random coefficients drawn per trial: K / n^2 times a standard normal from the
    trial's RNG is added to each normalised Cbar_nm, Sbar_nm of degrees ``from_degree``..N (to the
    table's value where it has one), the named Cbar20, Cbar30, Cbar22, Sbar22 excepted; the draws
    come after all the trial's other draws, in the order n, then m, then C before S."""

    K: float = Field(ge=0, le=POWER_LAW_K_MAX, description="sigma_n = K / n^2 of each normalised coefficient "
                     f"(0 <= K <= {POWER_LAW_K_MAX:g})")
    from_degree: WholeNumber | None = Field(None, ge=2, description="the lowest degree drawn; null: 3 over the "
                                            "body's low-degree field, or the table's degree + 1 over a table")


class TruthFieldSpec(_Strict):
    """A degree-N truth field (issue 29), propagated by :func:`liaison.gravity.propagate_sh`.

    The four named terms J2, J3, C22, S22 are always the truth's low-degree values, ``body.J2``,
    ``J3``, ``C22``, ``S22`` when ``truth.coefficients`` lists them and 0 otherwise (what
    :meth:`Scenario.true_field` returns and the metrics compare with); the field adds every other
    term: the table's (``coefficients``: a published set's name or an inline table) truncated to
    ``degree``, and the ``power_law``'s per-trial draws. The GM is the truth's,
    ``body.mu (1 + truth.gm_offset)``; the reference radius the table's (VESTA20H: 265 km) or
    ``body.radius``; the field turns with the body (``body.omega``, ``body.W0``).
    """

    degree: WholeNumber = Field(ge=2, description="the truth field's degree N (at most gravity.MAX_DEGREE)")
    coefficients: FieldCoefficients | None = Field(
        None, description="the terms other than J2, J3, C22, S22: a published set (\"VESTA20H\", to degree 8) or "
        "an inline 4-pi normalised table {C, S, radius}; null: none (the body's low-degree field, plus the power law)")
    power_law: PowerLawSpec | None = Field(None, description="Kaula-type coefficients drawn per trial on top")

    @model_validator(mode="after")
    def _tables(self) -> "TruthFieldSpec":
        from liaison.gravity_checks import MAX_DEGREE, GravityInputError, _field_arrays

        if self.degree > MAX_DEGREE:
            raise _located("TruthFieldSpec", ("degree",), f"degree {self.degree} is beyond gravity.MAX_DEGREE = "
                           f"{MAX_DEGREE}", self.degree)
        table_degree = None
        if isinstance(self.coefficients, FieldTableSpec):
            try:
                C, _ = _field_arrays(self.coefficients.C, self.coefficients.S)
            except GravityInputError as err:
                raise _located("TruthFieldSpec", ("coefficients", err.arg), err.msg, None) from None
            if C[0, 0] != 1.0:
                raise _located("TruthFieldSpec", ("coefficients", "C"), f"C[0][0] = {C[0, 0]}; the central term of "
                               "a truth field is 1 (its GM is the truth's, body.mu (1 + truth.gm_offset))", C[0, 0])
            table_degree = C.shape[0] - 1
        elif self.coefficients is not None:
            table_degree = field_set(self.coefficients).degree
        if table_degree is not None and self.degree > table_degree and self.power_law is None:
            raise _located("TruthFieldSpec", ("degree",), f"degree {self.degree} is beyond the table's "
                           f"{table_degree}: lower it, or add a power_law for the degrees above the table",
                           self.degree)
        if self.power_law is not None and self.power_law.from_degree is not None \
                and self.power_law.from_degree > self.degree:
            raise _located("TruthFieldSpec", ("power_law", "from_degree"), f"from_degree "
                           f"{self.power_law.from_degree} is above the field's degree {self.degree}",
                           self.power_law.from_degree)
        return self

    def table_degree(self) -> int | None:
        """The degree of the table (None without one)."""
        if self.coefficients is None:
            return None
        if isinstance(self.coefficients, FieldTableSpec):
            return len(self.coefficients.C) - 1
        return field_set(self.coefficients).degree

    def first_drawn_degree(self) -> int:
        """The power law's lowest degree: ``from_degree``, else 3, or the table's degree + 1."""
        if self.power_law is not None and self.power_law.from_degree is not None:
            return self.power_law.from_degree
        td = self.table_degree()
        return 3 if td is None else td + 1


def field_set(name: str):
    """The published field ``name`` (:data:`FIELD_SETS`) from :mod:`liaison.gravity_data`."""
    from liaison import gravity_data

    return {"VESTA20H": gravity_data.VESTA20H}[name]


class TruthSpec(_Strict):
    """What the simulation draws from where it differs from the filters' model (issue 25).

    Only the truth simulation (:func:`liaison.simulate.simulate`) and the bounds about the
    truth (:mod:`liaison.crlb`, :mod:`liaison.misspecified`) read this block; the filters
    never do: they keep ``measurement_noise``, ``body.mu`` and a range without bias.
    ``coefficients``: the terms of the truth's field (their values: ``body.J2``, ``J3``,
    ``C22``, ``S22``). ``measurement_noise``: the R the simulated noise is drawn from (null:
    the filters' own ``measurement_noise``, and a variance left out is the filters' own too).
    ``range_bias``: km added to every simulated range. ``gm_offset``: the truth propagates
    with ``body.mu (1 + gm_offset)``; the initial states are the orbits' elements with
    ``body.mu`` either way, so only the force differs. ``field``: a degree-N truth field
    (:class:`TruthFieldSpec`), null for the field of ``coefficients``; left out of a dump while null.
    The defaults simulate exactly what the filters model, bit for bit as before the block.
    """

    coefficients: list[Literal["J2", "J3", "C22", "S22"]] = Field(
        ["J2"], description="terms of the truth model (its values: body.J2, J3, C22, S22); C22 and S22 turn "
        "with the body (body.omega, body.W0); the filters' model has them only when estimator.estimate lists them")
    measurement_noise: MeasurementNoiseSpec | None = Field(
        None, description="R of the simulated measurements (km^2, km^2/s^2); null: the filters' own "
        "measurement_noise, and a variance left out here is the filters' own too. The filters always weigh the "
        "data with measurement_noise")
    range_bias: float = Field(0.0, ge=-RANGE_BIAS_MAX, le=RANGE_BIAS_MAX,
                              description=f"km added to every simulated range (|bias| <= {RANGE_BIAS_MAX:g}); "
                              "the filters model none")
    gm_offset: float = Field(0.0, ge=-GM_OFFSET_MAX, le=GM_OFFSET_MAX,
                             description="relative GM offset: the truth propagates with body.mu (1 + gm_offset), the "
                             f"filters with body.mu (|offset| <= {GM_OFFSET_MAX:g})")

    initial_error_scale: float | None = Field(
        None, gt=0, le=INITIAL_ERROR_SCALE_MAX,
        description="the truth's initial states lie this many times farther from the filters' initial estimate "
        "than P0 says (the estimate's error is drawn from scale^2 P0; the filters keep P0). null: 1, bit for bit "
        "as before the field; a stress for the repair (issue 25), not a fault of the data")
    field: TruthFieldSpec | None = Field(
        None, description="a degree-N truth field (issue 29): {degree, coefficients (\"VESTA20H\" or an inline "
        "normalised table), power_law {K, from_degree}}; null: the field of truth.coefficients (J2, J3, C22, S22). "
        "The filters' model is unchanged")

    @model_serializer(mode="wrap")
    def _without_a_null_field(self, handler):
        """``field`` is left out of a dump while it is null, so every scenario without it dumps
        (and hashes, and is stored) exactly as before the field existed."""
        out = handler(self)
        for name in ("field", "initial_error_scale"):
            if isinstance(out, dict) and name in out and out[name] is None:
                out.pop(name)
        return out

    @model_validator(mode="after")
    def _distinct(self) -> "TruthSpec":
        if len(set(self.coefficients)) != len(self.coefficients):
            raise _located("TruthSpec", ("coefficients",), "duplicate entries", self.coefficients)
        return self


class ProcessNoiseSpec(_Strict):
    """Continuous white-noise acceleration; Q = blkdiag(Qb, Qb)."""

    spectral_density: float = Field((1.0e-12) ** 2, gt=0, le=1e-6,
                                    description="sigma_a^2, km^2/s^3; at most 1e-6 (sigma_a 1 m/s^2 in a 1 s "
                                    "step, far beyond any unmodelled acceleration near a small body)")


class UKFSpec(_Strict):
    """Scaled unscented transform parameters (Wan & van der Merwe 2000)."""

    alpha: float = Field(
        1.0, ge=1e-6, le=1,
        description="sigma-point spread; the paper uses 0.01 (points 0.035 sigma from the centre, which samples "
        "almost none of the measurement's nonlinearity); 1.0 is the default (docs/method.md). Below 1e-6 the "
        "spread alpha^2 (L + kappa) underflows against the state and the weights divide by zero",
    )
    beta: float = Field(2.0, ge=0)
    kappa: float = Field(0.0, ge=-11.0, description="must keep L + kappa > 0 (L = 12)")
    update_iterations: int = Field(
        2, ge=0, le=20,
        description="re-linearise each hypothesis' measurement update this many times over its own posterior "
        "(iterated posterior linearisation, liaison.ukf.iterated_bank_update); 0 = the unscented update of the "
        "paper; 2 is the default (docs/method.md, \"The bank's update, re-linearised\"); the EKF ignores it",
    )
    close_approach_gate: float = Field(
        3.0, ge=0,
        description="skip a measurement when the predicted range is within this many relative-position "
        "sigmas of zero (0 = never, as in the paper); see liaison.measurements.close_approach",
    )


class GridSpec(_Strict):
    """Hypothesis values of one coefficient: ``count`` values from ``min`` to ``max``."""

    min: float
    max: float
    count: WholeNumber = Field(ge=1, le=10_000)
    spacing: Literal["log", "linear"] = "log"

    @model_validator(mode="after")
    def _check(self) -> "GridSpec":
        if self.count > 1 and not self.min < self.max:
            raise _located("GridSpec", ("max",), f"grid is empty or inverted: min ({self.min}) must be below "
                           f"max ({self.max})", self.max)
        if self.count == 1 and self.min != self.max:
            raise _located("GridSpec", ("max",), "a grid of one value needs min == max", self.max)
        if self.spacing == "log" and (self.min == 0 or self.max == 0 or (self.min > 0) != (self.max > 0)):
            raise _located("GridSpec", ("spacing",), "log spacing needs min and max of the same sign and nonzero; "
                           "use spacing 'linear'", self.spacing)
        return self

    def values(self) -> np.ndarray:
        """(count,) grid values, log-spaced in magnitude (sign kept) or linear."""
        if self.count == 1:
            return np.array([self.min])
        if self.spacing == "linear":
            return np.linspace(self.min, self.max, self.count)
        sign = 1.0 if self.min > 0 else -1.0
        lo, hi = sorted((abs(self.min), abs(self.max)))
        mags = np.geomspace(lo, hi, self.count)
        return np.sort(sign * mags)


def _none_or_spec(tag: str):
    """The discriminator of a ``"none" | Spec`` field: a string is validated as "none", anything
    else as the spec, so a mistake inside the spec is reported once, at its own field,
    without the other branch's "Input should be 'none'" beside it."""
    return lambda value: "none" if isinstance(value, str) else tag


class StopRuleSpec(_Strict):
    """When the bank stops refining its grid for good (docs/method.md, "Stop rule").

    ``min_shrink``: skip, and stop refining, when a refinement would shrink the grid's
    span by less than this factor on every coefficient (0 = never). ``hold_steps``: stop
    refining once Psi has held at or above the threshold for this many steps in a row
    (0 = never). Both use only what the filter knows.
    """

    min_shrink: float = Field(0.0, ge=0, le=1000, description="factor; 0 disables")
    hold_steps: int = Field(0, ge=0, le=100_000, description="steps; 0 disables")


class MMAESpec(_Strict):
    """MMAE bank: one grid per estimated coefficient, the Psi trigger and refinement rule."""

    grids: dict[str, GridSpec]
    psi_threshold: float = Field(10.0, gt=0, lt=100, description="refine when Psi(t) < this, percent")
    refinement: Literal["paper", "robust"] = Field(
        "robust",
        description="'paper': re-centre at the weighted mean, span +-3 sigma_J; "
        "'robust': the same, with the span floored at the local grid spacing and each new "
        "hypothesis started from the state the bank implies for its J (see docs/method.md)",
    )
    @field_validator("grids")
    @classmethod
    def _names(cls, grids: dict[str, GridSpec]) -> dict[str, GridSpec]:
        if not grids:
            raise ValueError("at least one coefficient grid is needed")
        tesseral = sorted(set(grids) & set(TESSERAL))
        if tesseral:
            raise ValueError(f"{', '.join(tesseral)} cannot be on the grid: the bank runs over "
                             f"{', '.join(COEFFICIENTS)} only; estimate {', '.join(tesseral)} in the augmented state "
                             f"(list it in estimator.estimate and give estimator.priors.{tesseral[0]}), or list it in "
                             "truth.coefficients to put it in the truth only")
        unknown = set(grids) - set(COEFFICIENTS)
        if unknown:
            raise ValueError(f"unknown coefficient(s) {sorted(unknown)}; known: {list(COEFFICIENTS)}")
        return {name: grids[name] for name in COEFFICIENTS if name in grids}

    @property
    def hypothesis_count(self) -> int:
        return int(np.prod([g.count for g in self.grids.values()]))

    @model_validator(mode="after")
    def _threshold_can_trigger(self) -> "MMAESpec":
        """Psi >= 100/N always; a threshold at or below it never refines (N = 1: a plain UKF)."""
        floor = 100.0 / self.hypothesis_count
        if self.hypothesis_count > 1 and self.psi_threshold <= floor:
            raise _located("MMAESpec", ("psi_threshold",),
                           f"psi_threshold {self.psi_threshold}% can never trigger: Psi = 100/(N sum w^2) is at least "
                           f"100/N = {floor:.4g}% for N = {self.hypothesis_count} hypotheses; choose a threshold above it",
                           self.psi_threshold)
        return self


class BankStart(_Strict):
    """The augmented filter starts from the bank's weights at the hand-over (its MMSE state and
    the spread of J, inflated; docs/method.md, "Hand-over")."""

    kind: Literal["bank"] = "bank"


class BatchStart(_Strict):
    """The augmented filter starts from a batch least-squares fit of (x0, J) to the measurements
    up to the hand-over (the P0 prior and the initial grid's spread as J's prior), propagated to
    the hand-over, when the fit passes its chi-square test and the measurements span
    ``min_periods`` orbits; else from the bank's weights (docs/method.md, "Batch start")."""

    kind: Literal["batch"] = "batch"
    min_periods: float = Field(1.0, ge=0, le=1000, description="orbital periods of spacecraft 1 the measurements "
                               "must span (a shorter arc's orbit fit has a curved posterior that its Gauss-Newton "
                               "covariance misrepresents)")


class SinglePasses(_Strict):
    """The augmented filter stays one Gaussian through every pass."""

    kind: Literal["single"] = "single"


SPLIT_THRESHOLD = 10.0  # the curvature ratio above which a component is split
SPLIT_MIN_SPREAD = 0.2  # the narrowest split: children of 0.2 times the parent's sigma along the direction
SPLIT_MAX_SPREAD = 0.7  # the widest: a split into children nearly as wide as the parent would be none
MIXTURE_MAX = 24  # the most components carried (the lowest-weight ones go first)
MIXTURE_PRUNE = 1e-6  # a component below this weight is dropped
MERGE_DISTANCE2 = 1.0  # components closer than this squared Mahalanobis distance are merged


class SplitPasses(_Strict):
    """The augmented filter as a Gaussian sum at the passes (docs/method.md, "Split passes",
    "Keeping the modes"): before a measurement whose range is far from linear over a component
    (its largest relative-position variance / (2 range x range-noise sigma) exceeds
    ``threshold``), the component is split along that direction into children of
    ``min_spread``-``max_spread`` of its sigma; the measurements weigh the components, those
    within ``merge_distance2`` are merged and those below ``prune_weight`` dropped, at most
    ``max_components`` kept. The estimate is the mixture's mean and covariance."""

    kind: Literal["split"] = "split"
    threshold: float = Field(SPLIT_THRESHOLD, gt=0, description="curvature ratio (range-noise sigmas) above which a "
                             "component is split")
    min_spread: float = Field(SPLIT_MIN_SPREAD, gt=0, lt=1, description="narrowest child, times the parent's sigma")
    max_spread: float = Field(SPLIT_MAX_SPREAD, gt=0, lt=1, description="widest child, times the parent's sigma")
    max_components: int = Field(MIXTURE_MAX, ge=3, le=1000, description="the most components carried")
    prune_weight: float = Field(MIXTURE_PRUNE, gt=0, lt=1, description="a component below this weight is dropped")
    merge_distance2: float = Field(MERGE_DISTANCE2, ge=0, description="components closer than this squared "
                                   "Mahalanobis distance are merged")
    weights: Literal["innovation-fit", "likelihood"] = Field(
        "innovation-fit", description="'innovation-fit': each component's weight follows -0.5 e^T S^-1 e alone, and "
        "the pass check leaves a mixture of several components alone (the default: keeping the modes); "
        "'likelihood': the Gaussian log-likelihood, whose 0.5 log det S term pays the sharpest components")
    bank_hands_over: bool = Field(True, description="the bank hands over before a measurement whose range is that far "
                                  "from linear over its fused estimate, so that the augmented filter, which can be "
                                  "split, takes the pass")


class HandoverSpec(_Strict):
    """Hand-over from the MMAE bank to one augmented-state filter (docs/method.md, "Hand-over").

    When: after at least ``min_refinements`` grid refinements, once every coefficient's
    in-flight sigma_J (its weighted spread, floored at the grid's local spacing) is at most
    ``sigma_rel`` of |J|. How it starts: ``start`` (the bank's weights, or a batch fit). How it
    takes a pass: ``passes`` (one Gaussian, or a Gaussian sum). The augmented filter uses its
    own unscented parameters, coordinates and iterated update; ``pass_check`` tests it once
    per pass against a batch fit.
    """

    sigma_rel: float = Field(0.1, gt=0, le=10, description="hand over when sigma_J <= sigma_rel |J|")
    min_refinements: int = Field(1, ge=0, le=1000)
    inflation: float = Field(3.0, ge=1, le=100, description="factor on the hand-over sigma_J")
    start: Annotated[BankStart | BatchStart, Field(discriminator="kind")] = BatchStart()
    passes: Annotated[SinglePasses | SplitPasses, Field(discriminator="kind")] = SplitPasses()
    pass_check: bool = Field(True, description="once per pass, at the farthest range between two passes (the "
                             "measured range-rate turns from positive to negative), test the augmented filter against "
                             "a batch fit of every measurement so far and re-start it from the fit when the fit passes "
                             "its chi-square test and the filter's mean lies beyond its own chi-square limit from it "
                             "(docs/method.md, \"Pass check\")")
    fit_test_alpha: float = Field(1e-3, gt=0, lt=1, description="false-alarm probability of a batch fit's chi-square "
                                  "test (the batch start's fit and the checks' fits): a fit beyond its limit is not used")
    check_alpha: float = Field(1e-3, gt=0, lt=1, description="false-alarm probability of the pass check's (and the "
                               "bank check's) disagreement test: the filter is re-started from the fit only beyond it")
    alpha: float = Field(1.0, gt=0, le=1, description="unscented alpha of the augmented filter")
    beta: float = Field(2.0, ge=0)
    kappa: float = Field(0.0, ge=-13.0, description="must keep L + kappa > 0 (L = 12 + nJ)")
    update_iterations: int = Field(3, ge=0, le=20, description="0: the unscented update; n >= 1: n iterations "
                                   "of the iterated posterior-linearisation update (IPLF)")
    coordinates: Literal["cartesian", "elements"] = Field(
        "elements", description="the augmented UKF's state for each spacecraft: equinoctial elements (liaison.elements), "
        "in which the orbit's uncertainty stays Gaussian under the flow, or position and velocity (docs/method.md, "
        "\"Element coordinates\"); a setting of the UKF: the EKF's augmented stage is Cartesian whatever it says")

    @property
    def split(self) -> "SplitPasses | None":
        """The Gaussian sum's settings, or None when the filter stays one Gaussian."""
        return self.passes if isinstance(self.passes, SplitPasses) else None


class ExperimentalSpec(_Strict):
    """Options that were tried and refused, or never run, kept so that the report's runs can be
    reproduced (docs/decisions.md, docs/method.md). None is part of the default pipeline; each
    says where it was decided."""

    restart_t0: bool = Field(False, description="at the hand-over, re-run the augmented filter from t0 over the "
                             "stored measurements with the bank's J as its prior, kept when it agrees with the bank's "
                             "state (needs estimator.handover.start 'bank'; refused on vesta-j2: docs/method.md, "
                             "\"Restart at t0\")")
    restart_test_alpha: float = Field(1e-3, gt=0, lt=1, description="false-alarm probability of the restart's "
                                      "agreement test with the bank's state (with restart_t0)")
    pass_check_warm_start: bool = Field(False, description="the pass check's fit is also started from the last "
                                        "accepted batch fit's (x0, J) (refused on held-out seed 3: docs/method.md, "
                                        "\"Warm start and bank check\")")
    bank_check: bool = Field(False, description="the pass check in the bank stage too: at each farthest range the "
                             "bank's fused state is tested against a batch fit, and the bank hands over from the fit "
                             "when it lies beyond its own chi-square limit (needs estimator.handover.start 'batch'; "
                             "refused on held-out seed 3)")
    update_parts: int = Field(1, ge=1, le=50, description="apply each measurement of the augmented filter as this many "
                              "tempered, re-linearised updates (Zanetti 2012; 1 = one update); UKF only (tried: the "
                              "'parts4' arm)")
    linearisation: Literal["cubature", "gauss-hermite"] = Field(
        "cubature", description="quadrature of the augmented filter's iterated update: the 2L-point cubature rule over "
        "the whole state, or the 3^6-point Gauss-Hermite rule over the relative state (Cartesian coordinates only; "
        "never adopted)")
    nis_gate: float = Field(0.0, ge=0, description="the augmented filter skips a measurement whose NIS exceeds this "
                            "(0 = never; never adopted)")
    stop_rule: Annotated[Annotated[Literal["none"], Tag("none")] | Annotated[StopRuleSpec, Tag("StopRuleSpec")],
                         Discriminator(_none_or_spec("StopRuleSpec"))] = Field(
        "none", description="stop refining the bank's grid for good (docs/method.md, \"Stop rule\"; tried on the "
        "previous default)")


class PriorSpec(_Strict):
    """Gaussian prior of an estimated coefficient that is not on the bank's grid: the
    bank's model holds it at ``mean``; at the hand-over it enters the augmented state
    with this mean and ``sigma``, uncorrelated (docs/method.md, "Estimating C22 and S22")."""

    mean: float = Field(ge=-1, le=1, description="prior mean, unnormalised, at body.radius")
    sigma: float = Field(gt=0, le=1, description="prior standard deviation, unnormalised")


class EstimatorSpec(_Strict):
    """The estimation pipeline after (or instead of) the bank: ``handover`` is "none"
    (the paper: the bank runs to the end) or a :class:`HandoverSpec`; ``smoother`` adds
    the batch smoother after the pass. ``estimate`` lists the estimated coefficients
    (null: the grid's keys, the paper's case); those not on the grid need a prior in
    ``priors`` and are estimated by the hand-over filter (checked in
    :class:`Scenario`, which knows the grid and the body)."""

    estimate: list[Literal["J2", "J3", "C22", "S22"]] | None = Field(
        None, description="the estimated coefficients (null: the grid's keys). Every grid coefficient must be "
        "listed; a listed coefficient that is not on the grid (C22, S22, or a zonal one) needs a prior in "
        "estimator.priors, stays at its prior mean in the bank and is estimated in the augmented state from the "
        "hand-over on")
    priors: dict[Literal["J2", "J3", "C22", "S22"], PriorSpec] = Field(
        {}, description="prior mean and sigma of each estimated coefficient that is not on the grid")
    estimate_degree: WholeNumber | None = Field(
        None, ge=2, le=ESTIMATE_DEGREE_LIMIT, description="estimate the degree-N set (issue 29): every fully normalised "
        f"Cbar_nm, Sbar_nm of 2 <= n <= N (N <= {ESTIMATE_DEGREE_LIMIT}; N = 4: 21 coefficients C20, C21, S21, ..., "
        "S44), in the hand-over state; the bank runs its (J2, J3) grid with the zonal model, J_n becomes "
        "Cbar_n0 = -J_n / N_n0, the others start from the power-law prior sigma_n = K / n^2 (prior_K). null: "
        "estimate is the set (J2, J3, C22, S22 names); the two cannot be combined")
    prior_K: float | None = Field(
        None, gt=0, le=POWER_LAW_K_MAX, description="K of the degree-N set's prior sigma_n = K / n^2; null: "
        "truth.field.power_law.K when the truth has one, else the body's default (Vesta: fitted to VESTA20H's "
        "degrees 3-8, Konopliv et al. 2014; liaison.shfield.kaula_K_of_table)")

    filter: Literal["ukf", "ekf"] = Field(
        "ukf", description="the filter of the bank and of the augmented stage: the unscented filter (the paper), "
        "or the extended Kalman filter (analytic state-transition matrix from the variational equations, same "
        "dynamics, noise and gates; liaison.ekf, docs/method.md \"EKF\")")
    handover: Annotated[Annotated[Literal["none"], Tag("none")] | Annotated[HandoverSpec, Tag("HandoverSpec")],
                        Discriminator(_none_or_spec("HandoverSpec"))] = HandoverSpec()
    smoother: bool = Field(True, description="after the pass, a batch least-squares fit of (x0, J) started from "
                           "the filter's answer (liaison.smoother); its J becomes the pipeline's answer when its "
                           "chi-square passes the test of smoother_test_alpha (docs/method.md, \"Batch smoother\")")
    smoother_test_alpha: float = Field(
        1e-3, ge=0, lt=1, description="false-alarm probability of the smoother fit's chi-square test (2K - nJ + nP "
        "degrees of freedom, nP the off-grid priors): a fit that fails it is re-started from a leading part of the "
        "pass, and when no start passes "
        "the filter's answer stands. 0 turns the test off: one start, always accepted (the smoother before the test)")

    repair: Literal["off", "wider-fit"] = Field(
        "off", description="when the truth-free self-check (liaison.selfcheck) flags a trial: \"off\", the answer "
        "stands with its verdict and sigma_J_checked; \"wider-fit\", a wider search for the ground fit (starts from "
        "the bank's surviving hypotheses, each mixture component, and along the fit's least-determined directions; "
        "liaison.estimator.repair) whose best fit is adopted when it passes the smoother's chi-square test and the "
        "re-check (docs/pipeline.md, \"Repair\")")

    @model_serializer(mode="wrap")
    def _without_defaults_added_later(self, handler):
        """``estimate_degree`` and ``prior_K`` while null, and ``repair`` while "off", are left out
        of a dump, so every scenario without them dumps (and hashes) exactly as before they existed."""
        out = handler(self)
        if isinstance(out, dict):
            for key in ("estimate_degree", "prior_K"):
                if out.get(key, 0) is None:
                    out.pop(key)
            if out.get("repair") == "off":
                out.pop("repair")
        return out

    @model_validator(mode="after")
    def _split_spread(self) -> "EstimatorSpec":
        """A split's narrowest child cannot be wider than its widest."""
        split = self.handover.split if self.handover != "none" else None
        if split is not None and split.min_spread > split.max_spread:
            raise _located("EstimatorSpec", ("handover", "passes", "min_spread"),
                           f"min_spread {split.min_spread} is above max_spread {split.max_spread}", split.min_spread)
        if self.repair != "off" and not (self.smoother and self.smoother_test_alpha > 0):
            raise _located("EstimatorSpec", ("repair",), f"repair \"{self.repair}\" adopts a fit only when it passes "
                           "the smoother's chi-square test: it needs smoother true and smoother_test_alpha > 0",
                           self.repair)
        return self


class ConvergenceSpec(_Strict):
    """The rule that classifies a trial as converged or outlier (docs/method.md).

    A trial converges when, at the final step, every estimated J is within its relative
    tolerance of the truth, and, over the steady-state window (the last
    ``window_fraction`` of the steps), the RMS of each of the 12 normalised state errors
    e_i / sigma_i (sigma from the fused P) is at most ``state_sigma_bound``.
    """

    window_fraction: float = Field(0.2, gt=0, le=1)
    J_rel_tolerance: dict[Literal["J2", "J3", "C22", "S22"], float] = Field({"J2": 0.01, "J3": 0.10})
    state_sigma_bound: float = Field(3.0, gt=0)

    @field_validator("J_rel_tolerance")
    @classmethod
    def _positive(cls, v: dict) -> dict:
        for name, tol in v.items():
            if not (tol > 0 and math.isfinite(tol)):
                raise ValueError(f"{name}: tolerance must be a positive finite number")
        return v


def _truth_noise_filled(data):
    """A field left out of ``truth.measurement_noise`` is the filters' own (``measurement_noise``,
    or its default), not the spec's default: ``{"range_variance": 4e-5}`` changes the truth's
    range noise alone. Anything else is returned as it is."""
    truth = data.get("truth") if isinstance(data, dict) else None
    noise = truth.get("measurement_noise") if isinstance(truth, dict) else None
    own = data.get("measurement_noise") if isinstance(data, dict) else None
    if not isinstance(noise, dict) or not isinstance(own, dict):
        return data
    missing = {k: own[k] for k in MeasurementNoiseSpec.model_fields if k in own and k not in noise}
    if not missing:
        return data
    return {**data, "truth": {**truth, "measurement_noise": {**missing, **noise}}}


class Scenario(_Strict):
    """One LiAISON study. See the module docstring for units and Table 2."""

    name: Name = Field("custom", min_length=1, max_length=64)
    description: Text = Field("", max_length=2000)
    body: BodySpec = BodySpec()
    orbits: list[OrbitSpec] = Field(min_length=2, max_length=2, description="spacecraft 1 and 2")
    initial_covariance: InitialCovarianceSpec = InitialCovarianceSpec()
    process_noise: ProcessNoiseSpec = ProcessNoiseSpec()
    measurement_noise: MeasurementNoiseSpec = MeasurementNoiseSpec()
    ukf: UKFSpec = UKFSpec()
    mmae: MMAESpec
    estimator: EstimatorSpec = EstimatorSpec()
    duration_periods: float = Field(2.0, gt=0, le=1000, description="duration in periods of spacecraft 1")
    steps: WholeNumber = Field(100, ge=1, le=100_000, description="filter steps (measurements after t0)")
    truth: TruthSpec = Field(TruthSpec(), description="what the simulated truth draws from where it differs from "
                             "the filters' model (its coefficients, measurement noise, range bias, GM offset); the "
                             "filters never read it")
    propagator_substeps: WholeNumber = Field(
        2, ge=1, le=100,
        description="RKN8 substeps per filter step; 2 keeps the integration error (3e-11 km per step) below "
        "the paper's process noise (about 2e-9 km per step), 1 does not (3-6e-9 km) and NEES grows",
    )
    convergence: ConvergenceSpec = ConvergenceSpec()
    experimental: ExperimentalSpec = Field(ExperimentalSpec(), description="options tried and refused, or never "
                                           "run, kept for the report's runs; none is part of the default")
    trials: WholeNumber = Field(100, ge=1, le=100_000)
    seed: WholeNumber = Field(0, ge=0, le=2**63 - 1)

    @model_validator(mode="before")
    @classmethod
    def _upgrade(cls, data):
        """Files of the shape before the settings became sum types load as they did
        (:func:`liaison.upgrade.upgrade_scenario`); what the current shape cannot express is
        refused at its new field."""
        try:
            return _truth_noise_filled(upgrade_scenario(data))
        except ScenarioError as err:
            raise _located("Scenario", err.loc, err.msg, None) from None

    @model_validator(mode="after")
    def _check(self) -> "Scenario":
        for k, orbit in enumerate(self.orbits):
            periapsis = orbit.a * (1 - orbit.e)
            if periapsis <= self.body.radius:
                raise _located("Scenario", ("orbits", k),
                               f"periapsis a(1-e) = {periapsis:.6g} km is at or below the surface "
                               f"(radius {self.body.radius:.6g} km)", orbit.model_dump())
        self._check_truth_field()
        self._check_estimated_set()
        self._check_experimental()
        return self

    def _check_truth_field(self) -> None:
        """A degree-N truth field holds the truth's named terms, and every orbit's periapsis lies
        outside its reference radius (where the series converges); each error names its field."""
        field = self.truth.field
        if field is None:
            return
        beyond = [c for c in self.truth.coefficients if NAMED_ENTRIES[c][1] > field.degree]
        if beyond:
            raise _located("Scenario", ("truth", "field", "degree"), f"degree {field.degree} cannot hold "
                           f"{', '.join(beyond)}, which truth.coefficients lists", field.degree)
        radius = self.true_field_radius
        for k, orbit in enumerate(self.orbits):
            periapsis = orbit.a * (1 - orbit.e)
            if periapsis <= radius:
                raise _located("Scenario", ("orbits", k),
                               f"periapsis a(1-e) = {periapsis:.6g} km is inside the reference radius {radius:.6g} "
                               "km of truth.field, where its series need not converge", orbit.model_dump())

    def _check_experimental(self) -> None:
        """Each tried option only where it means something; each error names its field."""
        x, rule, loc = self.experimental, self.estimator.handover, ("experimental",)
        needs = {"restart_t0": x.restart_t0, "pass_check_warm_start": x.pass_check_warm_start,
                 "bank_check": x.bank_check, "update_parts": x.update_parts > 1,
                 "linearisation": x.linearisation != "cubature", "nis_gate": x.nis_gate > 0}
        for name, on in needs.items():
            if on and rule == "none":
                raise _located("Scenario", loc + (name,), "acts on the hand-over's filter, and estimator.handover "
                               "is 'none'", getattr(x, name))
        if rule == "none":
            return
        if x.restart_t0 and rule.start.kind != "bank":
            raise _located("Scenario", loc + ("restart_t0",), "the restart at t0 replaces a start from the bank: set "
                           "estimator.handover.start to {\"kind\": \"bank\"}", x.restart_t0)
        if x.bank_check and rule.start.kind != "batch":
            raise _located("Scenario", loc + ("bank_check",), "the bank check hands over from a batch fit: set "
                           "estimator.handover.start to {\"kind\": \"batch\"}", x.bank_check)
        if x.pass_check_warm_start and not rule.pass_check:
            raise _located("Scenario", loc + ("pass_check_warm_start",), "warm-starts the pass check, and "
                           "estimator.handover.pass_check is false", x.pass_check_warm_start)
        if x.update_parts > 1 and self.estimator.filter == "ekf":
            raise _located("Scenario", loc + ("update_parts",), f"update_parts {x.update_parts} needs estimator.filter "
                           "'ukf': the EKF applies each measurement in one (iterated) update", x.update_parts)
        if x.linearisation != "cubature" and rule.coordinates == "elements":
            raise _located("Scenario", loc + ("linearisation",), f"linearisation {x.linearisation!r} works on the "
                           "Cartesian relative state; use 'cubature', or set estimator.handover.coordinates to "
                           "'cartesian'", x.linearisation)

    def _check_estimated_set(self) -> None:
        """The explicit estimated set (``estimator.estimate``) against the grid, the priors,
        the body and the pipeline; each error names the field to change."""
        est, grid = self.estimator.estimate, list(self.mmae.grids)
        priors = self.estimator.priors
        if self.estimator.estimate_degree is not None:
            self._check_degree_set()
            return
        if self.estimator.prior_K is not None:
            raise _located("Scenario", ("estimator", "prior_K"), "is the prior of the degree-N set: set "
                           "estimator.estimate_degree, or remove it", self.estimator.prior_K)
        if est is None:
            if priors:
                name = sorted(priors)[0]
                raise _located("Scenario", ("estimator", "priors", name),
                               f"{name} has a prior but estimator.estimate is not set: list the estimated "
                               f"coefficients there (the grid's {', '.join(grid)} and {name})", priors[name].model_dump())
            return
        if len(set(est)) != len(est):
            raise _located("Scenario", ("estimator", "estimate"), "duplicate entries", est)
        for name in grid:
            if name not in est:
                raise _located("Scenario", ("estimator", "estimate"),
                               f"{name} has a grid (mmae.grids.{name}) but is not estimated: list it in "
                               "estimator.estimate, or remove its grid", est)
        for name in priors:
            if name in grid:
                raise _located("Scenario", ("estimator", "priors", name),
                               f"{name} is on the grid (mmae.grids.{name}), whose span is its prior: remove its "
                               "entry from estimator.priors", priors[name].model_dump())
            if name not in est:
                raise _located("Scenario", ("estimator", "priors", name),
                               f"{name} has a prior but is not estimated: list it in estimator.estimate or remove "
                               "the prior", priors[name].model_dump())
        extra = [name for name in est if name not in grid]
        for name in extra:
            if name not in priors:
                raise _located("Scenario", ("estimator", "priors"),
                               f"{name} is estimated but not on the grid: give its prior mean and sigma in "
                               f"estimator.priors.{name} (the bank holds it at the mean, the hand-over filter "
                               "starts from both)", dict(priors))
        if not extra:
            return
        tesseral = [name for name in extra if name in TESSERAL]
        if tesseral and self.body.omega == 0.0:
            raise _located("Scenario", ("estimator", "estimate"),
                           f"estimating {', '.join(tesseral)} needs a rotating body (body.omega != 0): the "
                           "tesseral terms are estimated in the field that turns with the body", est)
        if self.estimator.handover == "none":
            raise _located("Scenario", ("estimator", "handover"),
                           f"{', '.join(extra)} {'is' if len(extra) == 1 else 'are'} estimated off the grid, in the "
                           "augmented state of the hand-over filter: estimator.handover cannot be 'none'", "none")
        if tesseral and self.estimator.filter == "ekf":
            raise _located("Scenario", ("estimator", "filter"),
                           f"estimating {', '.join(tesseral)} needs filter 'ukf': the EKF's transition matrix "
                           "models a zonal field", "ekf")

    def _check_degree_set(self) -> None:
        """``estimator.estimate_degree`` against the rest; each error names the field to change."""
        e, N = self.estimator, self.estimator.estimate_degree
        if e.estimate is not None:
            raise _located("Scenario", ("estimator", "estimate"), f"estimator.estimate_degree {N} names the whole "
                           "set of degrees 2..N (normalised C20, C21, S21, ...): the J2, J3, C22, S22 names of "
                           "estimator.estimate cannot be added to it; remove estimator.estimate", e.estimate)
        if e.priors:
            name = sorted(e.priors)[0]
            raise _located("Scenario", ("estimator", "priors", name), "the degree-N set's priors are the power "
                           "law's (estimator.prior_K): remove estimator.priors", e.priors[name].model_dump())
        for g in self.mmae.grids:
            if g not in ("J2", "J3") or int(g[1:]) > N:
                raise _located("Scenario", ("mmae", "grids", g), f"the bank's grid axis {g} has no entry in the "
                               f"degree-{N} set: with estimator.estimate_degree the grid is over J2"
                               + (" and J3" if N >= 3 else "") + f" (the set's Cbar_n0, n <= {N}); remove {g} "
                               f"or raise estimator.estimate_degree", self.mmae.grids[g].model_dump())
        if e.handover == "none":
            raise _located("Scenario", ("estimator", "handover"), f"the degree-{N} set is estimated in the "
                           "hand-over filter's state: estimator.handover cannot be 'none'", "none")
        if e.filter == "ekf":
            raise _located("Scenario", ("estimator", "filter"), "the degree-N set needs filter 'ukf': the EKF's "
                           "transition matrix models the J2/J3/C22/S22 field", "ekf")
        if self.experimental.bank_check:
            raise _located("Scenario", ("experimental", "bank_check"), "the bank check's fit is over the grid's "
                           "coefficients; it is not available with estimator.estimate_degree", True)
        if e.prior_K is None and (self.truth.field is None or self.truth.field.power_law is None) \
                and self.body.name != "Vesta":
            raise _located("Scenario", ("estimator", "prior_K"), f"no default power law for body {self.body.name!r} "
                           "(only Vesta's, from VESTA20H) and the truth has no truth.field.power_law: give "
                           "estimator.prior_K", None)

    def estimated_set_model(self):
        """The degree-N set's :class:`liaison.shfield.SHModel` (``estimator.estimate_degree``), else None."""
        N = self.estimator.estimate_degree
        if N is None:
            return None
        from liaison import gravity_data, shfield

        e, field = self.estimator, self.truth.field
        if e.prior_K is not None:
            K, source = float(e.prior_K), "estimator.prior_K"
        elif field is not None and field.power_law is not None:
            K, source = float(field.power_law.K), "truth.field.power_law.K"
        else:
            V = gravity_data.VESTA20H
            K = shfield.kaula_K_of_table(V.C, V.S, V.radius, self.body.radius)
            source = "Vesta's default: fitted to VESTA20H degrees 3-8 (Konopliv et al. 2014)"
        return shfield.SHModel(names=shfield.degree_names(N), radius=self.body.radius, grid=tuple(self.mmae.grids),
                               K=K, K_source=source)

    # --- derived quantities -----------------------------------------------------
    @property
    def estimated(self) -> list[str]:
        """Names of the estimated coefficients in the filters' state order: the grid's
        (canonical order J2, J3), then the off-grid ones of ``estimator.estimate``
        (canonical order J2, J3, C22, S22)."""
        return list(self.mmae.grids) + self.estimated_off_grid

    @property
    def estimated_off_grid(self) -> list[str]:
        """Estimated coefficients that are not on the grid (each has a prior), canonical order."""
        est = self.estimator.estimate or []
        return [name for name in ESTIMABLE if name in est and name not in self.mmae.grids]

    @property
    def hypothesis_count(self) -> int:
        return self.mmae.hypothesis_count

    @property
    def period_s(self) -> float:
        """Keplerian period of spacecraft 1, s."""
        return orbital_period(self.body.mu, self.orbits[0].a)

    @property
    def dt(self) -> float:
        """Filter step, s: duration_periods * T / steps."""
        return self.duration_periods * self.period_s / self.steps

    def true_coefficients(self) -> dict[str, float]:
        """Truth-model values of the zonal J2, J3 and of every estimated coefficient (so C22
        and S22 when estimated); terms absent from the truth are 0."""
        names = [c for c in ESTIMABLE if c in COEFFICIENTS or c in self.estimated]
        return {c: (getattr(self.body, c) if c in self.truth.coefficients else 0.0) for c in names}

    def true_field(self) -> dict[str, float]:
        """Every truth-model coefficient, J2, J3, C22 and S22 (unnormalised, at
        ``body.radius``); terms absent from the truth are 0."""
        return {c: (getattr(self.body, c) if c in self.truth.coefficients else 0.0) for c in TRUTH_COEFFICIENTS}

    @property
    def true_field_radius(self) -> float:
        """The reference radius of the truth's field, km: the table's (``truth.field.coefficients``;
        VESTA20H 265 km) or ``body.radius``."""
        field = self.truth.field
        coeffs = None if field is None else field.coefficients
        if coeffs is None:
            return self.body.radius
        if isinstance(coeffs, FieldTableSpec):
            return self.body.radius if coeffs.radius is None else coeffs.radius
        return field_set(coeffs).radius

    @property
    def true_mu(self) -> float:
        """The truth's gravitational parameter, km^3/s^2: ``body.mu (1 + truth.gm_offset)``
        (``body.mu`` itself, bit for bit, when the offset is 0)."""
        return self.body.mu * (1.0 + self.truth.gm_offset)

    @property
    def true_measurement_noise(self) -> MeasurementNoiseSpec:
        """The R the simulated noise is drawn from: ``truth.measurement_noise``, or the
        filters' own ``measurement_noise`` when that is null."""
        return self.measurement_noise if self.truth.measurement_noise is None else self.truth.measurement_noise

    def filter_fixed_coefficients(self) -> dict[str, float]:
        """Non-estimated zonal coefficients the filter uses: the truth value (known a priori).
        A tesseral term the filter does not estimate is absent from its model (0)."""
        truth = self.true_coefficients()
        return {c: truth[c] for c in COEFFICIENTS if c not in self.estimated}

    def prior_of(self, name: str) -> tuple[float, float]:
        """(mean, sigma) of an off-grid estimated coefficient (``estimator.priors``)."""
        p = self.estimator.priors[name]
        return float(p.mean), float(p.sigma)

    @property
    def filter_rotates(self) -> bool:
        """Whether the filters' model contains C22 or S22, so turns with the body."""
        return any(c in TESSERAL for c in self.estimated)

    def hypothesis_steps(self, trials: int | None = None) -> int:
        """Compute size, trials x hypotheses x steps."""
        return (self.trials if trials is None else trials) * self.hypothesis_count * self.steps
