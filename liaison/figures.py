"""The paper's figures as Plotly figures, built from the campaign Dataset.

Every function takes the :mod:`liaison.dataset` Dataset (``Campaign.to_xarray()`` or
``liaison.open_results(path)``) and returns a ``plotly.graph_objects.Figure`` in the
dashboard's visual language (the same colours, axes and legend placement as
``frontend/static/common.js``). As in the paper and the results JSON, the time-series
statistics use the converged trials (all trials if none converged); the numbers equal
the results JSON's ``metrics`` (``tests/test_figures.py`` checks it).

>>> from liaison import figures
>>> figs = figures.all_figures(ds)          # {"rmse_position": Figure, ...}
>>> figs["nees"].write_html("nees.html")    # or .show() in a notebook
"""

from __future__ import annotations

import json

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

COLORS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22", "#7f7f7f"]
GREEN, PINK, BLUE, RED = "#2ca02c", "#e377c2", "#1f77b4", "#d62728"
GRAY = "rgba(100,100,100,0.5)"
HOUR_S = 3600.0
TIME_AXIS = "time since t0 (h)"
JLABEL = {"J2": "J₂", "J3": "J₃"}


def _axis(title: str, **extra) -> dict:
    return {"title": {"text": title}, "automargin": True, "zeroline": False, "showline": True, "linecolor": "#999",
            "mirror": True, "gridcolor": "#e7e9ee", "exponentformat": "e", **extra}


def _scene_axis(title: str) -> dict:
    return {"title": {"text": title}, "showline": True, "linecolor": "#999", "gridcolor": "#e7e9ee",
            "exponentformat": "e"}


def _log_axis(title: str, **extra) -> dict:
    return _axis(title, type="log", exponentformat="power", dtick="D2", **extra)


def _layout(fig: go.Figure, title: str, **extra) -> go.Figure:
    fig.update_layout(
        title={"text": title, "x": 0.02, "xanchor": "left", "font": {"size": 14}},
        margin={"l": 70, "r": 20, "t": 44, "b": 88}, showlegend=True,
        legend={"orientation": "h", "x": 0, "xanchor": "left", "y": -0.2, "yanchor": "top", "font": {"size": 11}},
        paper_bgcolor="#fff", plot_bgcolor="#fff",
        font={"family": "system-ui, 'DejaVu Sans', sans-serif", "size": 12, "color": "#1d2430"},
        hovermode="closest", **extra)
    return fig


def _hours(ds) -> np.ndarray:
    return ds["t"].values / HOUR_S


SETS = ("converged", "all", "crlb5")  # as liaison.metrics.SETS


def statistics_trials(ds, over: str = "converged"):
    """The trials a figure's statistics use: ``over`` = "converged" (the headline verdict,
    as the paper; all trials if none converged), "all", or "crlb5" (J within 5
    trial-matched sigmas: a selection blind to the filter's covariance)."""
    if over == "all":
        return ds
    if over == "converged":
        keep = ds["converged"].values.astype(bool)
        return ds.isel(trial=np.flatnonzero(keep)) if keep.any() else ds
    if over == "crlb5":
        keep = ds["verdict"].sel(criterion="crlb5").values.astype(bool)
        if not keep.any():
            raise ValueError("no trial passes crlb5")
        return ds.isel(trial=np.flatnonzero(keep))
    raise ValueError(f"over must be one of {', '.join(SETS)}, got {over!r}")


def _rmse(err: np.ndarray) -> np.ndarray:
    """Paper's Xi: sqrt(mean over trials of |e_k|^2); err (n, K+1, d) -> (K+1,)."""
    return np.sqrt(np.mean(np.sum(err * err, axis=-1), axis=0))


def _err(ds) -> np.ndarray:
    return ds["x_est"].values - ds["x_true"].values


def _jname(n) -> str:
    return JLABEL.get(str(n), str(n))


def rmse_state(ds, kind: str = "position", over: str = "converged") -> go.Figure:
    """Position (km) or velocity (km/s) RMSE per spacecraft over the trials, log axis."""
    off, unit = {"position": (0, "km"), "velocity": (3, "km/s")}[kind]
    err, t = _err(statistics_trials(ds, over)), _hours(ds)
    fig = go.Figure([go.Scatter(x=t, y=_rmse(err[..., sc * 6 + off:sc * 6 + off + 3]), name=f"S/C {sc + 1}",
                                mode="lines", line={"color": COLORS[sc]}) for sc in (0, 1)])
    return _layout(fig, f"{kind.capitalize()} RMSE per spacecraft", xaxis=_axis(TIME_AXIS),
                   yaxis=_log_axis(f"{kind} RMSE ({unit})"))


def rmse_J(ds, over: str = "converged") -> go.Figure:
    """RMSE of each estimated coefficient over the trials, log axis."""
    s, t = statistics_trials(ds, over), _hours(ds)
    err = s["J_est"].values - s["J_true"].values
    names = [str(n) for n in ds["coefficient"].values]
    fig = go.Figure([go.Scatter(x=t, y=_rmse(err[..., c:c + 1]), name=f"{_jname(n)} RMSE", mode="lines",
                                line={"color": COLORS[c + 2]}) for c, n in enumerate(names)])
    return _layout(fig, f"{' and '.join(map(_jname, names))} RMSE over the trials", xaxis=_axis(TIME_AXIS),
                   yaxis=_log_axis("RMSE (dimensionless)"))


def _bounds_traces(fig, t, trials_err, est3, emp3, row, first, est_color=GREEN):
    x = np.concatenate([np.append(t, np.nan)] * len(trials_err)) if len(trials_err) else t[:0]
    y = np.concatenate([np.append(e, np.nan) for e in trials_err]) if len(trials_err) else t[:0]
    fig.add_trace(go.Scattergl(x=x, y=y, name="Monte Carlo trials", legendgroup="trials", showlegend=first,
                               mode="lines", line={"color": GRAY, "width": 1}, hoverinfo="skip"), row=row, col=1)
    for sign in (1, -1):
        fig.add_trace(go.Scatter(x=t, y=sign * est3, name="estimated ±3σ", legendgroup="est",
                                 showlegend=first and sign > 0, mode="lines", line={"color": est_color, "width": 2}),
                      row=row, col=1)
        fig.add_trace(go.Scatter(x=t, y=sign * emp3, name="empirical ±3σ", legendgroup="emp",
                                 showlegend=first and sign > 0, mode="lines",
                                 line={"color": PINK, "width": 2, "dash": "dash"}), row=row, col=1)


def state_consistency(ds, spacecraft: int = 1, kind: str = "position", over: str = "converged") -> go.Figure:
    """Errors of every statistics trial (gray) with the estimated ±3σ (mean over trials of
    3 sqrt(P_ii)) and the empirical ±3σ (3 x std over trials of the error), x, y, z."""
    off, unit = {"position": (0, "km"), "velocity": (3, "km/s")}[kind]
    s, t = statistics_trials(ds, over), _hours(ds)
    err = _err(s)
    sig = np.sqrt(np.diagonal(s["P"].values, axis1=-2, axis2=-1))
    fig = make_subplots(rows=3, cols=1, shared_xaxes=True, vertical_spacing=0.04)
    for r, comp in enumerate("xyz"):
        i = (spacecraft - 1) * 6 + off + r
        _bounds_traces(fig, t, err[..., i], 3 * sig[..., i].mean(axis=0), 3 * err[..., i].std(axis=0), r + 1, r == 0)
        fig.update_yaxes(_axis(f"{comp} error ({unit})"), row=r + 1, col=1)
    fig.update_xaxes(_axis(""), row=1, col=1)
    fig.update_xaxes(_axis(""), row=2, col=1)
    fig.update_xaxes(_axis(TIME_AXIS), row=3, col=1)
    return _layout(fig, f"S/C {spacecraft} {kind} error and ±3σ bounds (x, y, z)", height=720)


def J_consistency(ds, over: str = "converged") -> go.Figure:
    """Error of the MMSE estimate of each coefficient per trial with estimated (mean of
    3 sigma_J) and empirical ±3σ bounds."""
    s, t = statistics_trials(ds, over), _hours(ds)
    names = [str(n) for n in ds["coefficient"].values]
    err = s["J_est"].values - s["J_true"].values
    sig = s["sigma_J"].values
    fig = make_subplots(rows=len(names), cols=1, shared_xaxes=True, vertical_spacing=0.06)
    for c, n in enumerate(names):
        _bounds_traces(fig, t, err[..., c], 3 * sig[..., c].mean(axis=0), 3 * err[..., c].std(axis=0), c + 1, c == 0,
                       est_color=BLUE)
        fig.update_yaxes(_axis(f"{_jname(n)} error (dimensionless)"), row=c + 1, col=1)
    fig.update_xaxes(_axis(TIME_AXIS), row=len(names), col=1)
    return _layout(fig, f"{' and '.join(map(_jname, names))} estimation error with ±3σ bounds",
                   height=360 * len(names))


def _chi2_band(dof: int, n: int) -> tuple[float, float]:
    from liaison.metrics import chi2_band

    return chi2_band(dof, n)


def _band_figure(t, mean, band, dof, label, title) -> go.Figure:
    fig = go.Figure([
        go.Scatter(x=t, y=mean, name=f"average {label}", mode="lines", line={"color": BLUE}),
        go.Scatter(x=[t[0], t[-1]], y=[band[1]] * 2, name="95 % band", legendgroup="band", mode="lines",
                   line={"color": RED, "dash": "dash"}),
        go.Scatter(x=[t[0], t[-1]], y=[band[0]] * 2, name="95 % band", legendgroup="band", showlegend=False,
                   mode="lines", line={"color": RED, "dash": "dash"}),
        go.Scatter(x=[t[0], t[-1]], y=[dof] * 2, name=f"expected ({dof} dof)", mode="lines",
                   line={"color": "#222", "dash": "dot"}),
    ])
    return _layout(fig, title, xaxis=_axis(TIME_AXIS), yaxis=_log_axis(label))


def nees(ds, over: str = "converged") -> go.Figure:
    """Average NEES of the fused state over the statistics trials with its 95 % chi-square band."""
    s = statistics_trials(ds, over)
    return _band_figure(_hours(ds), s["nees"].values.mean(axis=0), _chi2_band(12, s.sizes["trial"]), 12, "NEES",
                        f"Average NEES over {s.sizes['trial']} {over} trials (12 dof) and its 95 % band")


def nis(ds, over: str = "converged") -> go.Figure:
    """Average NIS of the fused innovation over the statistics trials (steps 1..K) with its band."""
    s = statistics_trials(ds, over)
    t = _hours(ds)[1:]
    return _band_figure(t, s["nis"].values[:, 1:].mean(axis=0), _chi2_band(2, s.sizes["trial"]), 2, "NIS",
                        f"Average NIS over {s.sizes['trial']} {over} trials (2 dof) and its 95 % band")


def psi(ds, trial: int | None = None) -> go.Figure:
    """Psi(t) of one trial (default the first) with the refinement threshold and its refinements."""
    i = 0 if trial is None else int(np.flatnonzero(ds["trial"].values == trial)[0])
    one, t = ds.isel(trial=i), _hours(ds)
    threshold = json.loads(ds.attrs["scenario_json"])["mmae"]["psi_threshold"] if ds.attrs.get("scenario_json") else None
    refined = one["refined"].values.astype(bool)
    traces = [go.Scatter(x=t, y=one["psi"].values, name="Ψ(t)", mode="lines", line={"color": BLUE}),
              go.Scatter(x=t[refined], y=one["psi"].values[refined], name="grid refined", mode="markers",
                         marker={"color": RED, "size": 8, "symbol": "x"})]
    if threshold is not None:
        traces.append(go.Scatter(x=[t[0], t[-1]], y=[threshold] * 2, name=f"threshold {threshold:g} %", mode="lines",
                                 line={"color": "#222", "dash": "dash"}))
    return _layout(go.Figure(traces), f"Hypothesis diversity Ψ(t) of trial {int(one['trial'])}",
                   xaxis=_axis(TIME_AXIS), yaxis=_axis("Ψ (%)", rangemode="tozero"))


def refinement_histogram(ds) -> go.Figure:
    """When the grids were refined, over every trial."""
    t = _hours(ds)
    times = np.concatenate([t[np.flatnonzero(r)] for r in ds["refined"].values.astype(bool)])
    fig = go.Figure([go.Histogram(x=times, name="refinements", marker={"color": BLUE},
                                  xbins={"start": 0.0, "end": float(t[-1]), "size": float(t[-1]) / 20 or 1.0})])
    return _layout(fig, f"Refinement times over {ds.sizes['trial']} trials ({times.size} refinements)",
                   xaxis=_axis(TIME_AXIS), yaxis=_axis("count"), bargap=0.05)


def orbits(ds, trial: int | None = None) -> go.Figure:
    """3D true and estimated orbits of one trial (km)."""
    i = 0 if trial is None else int(np.flatnonzero(ds["trial"].values == trial)[0])
    one = ds.isel(trial=i)
    traces = []
    for sc in (0, 1):
        for var, dash, label in (("x_true", "solid", "true"), ("x_est", "dot", "estimated")):
            r = one[var].values[:, sc * 6:sc * 6 + 3]
            traces.append(go.Scatter3d(x=r[:, 0], y=r[:, 1], z=r[:, 2], mode="lines", name=f"S/C {sc + 1} {label}",
                                       line={"color": COLORS[sc], "dash": dash, "width": 4}))
    fig = go.Figure(traces)
    return _layout(fig, f"3D orbits of trial {int(one['trial'])}: true and estimated",
                   scene={"xaxis": _scene_axis("x (km)"), "yaxis": _scene_axis("y (km)"),
                          "zaxis": _scene_axis("z (km)"), "aspectmode": "data"})


def all_figures(ds, over: str = "converged") -> dict[str, go.Figure]:
    """Every figure, keyed by name (the order of the dashboard's job page); the statistics
    over the ``over`` set of trials (see :func:`statistics_trials`)."""
    figs = {"rmse_position": rmse_state(ds, "position", over), "rmse_velocity": rmse_state(ds, "velocity", over),
            "rmse_J": rmse_J(ds, over)}
    for sc in (1, 2):
        for kind in ("position", "velocity"):
            figs[f"consistency_sc{sc}_{kind}"] = state_consistency(ds, sc, kind, over)
    figs.update(consistency_J=J_consistency(ds, over), nees=nees(ds, over), nis=nis(ds, over), psi=psi(ds),
                refinements=refinement_histogram(ds), orbits=orbits(ds))
    return figs
