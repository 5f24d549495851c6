"""Draw the worked study of docs/studies.md: the bounds map beside the Monte Carlo map.

    liaison study docs/studies/vesta-j2j3-noise-inclination-bounds.json --bounds-only --out bounds.nc
    liaison study docs/studies/vesta-j2j3-noise-inclination.json --workers 2 --out mc.nc
    python scripts/worked_study.py bounds.nc mc.nc docs/figures/study-vesta-j2j3.png
"""

from __future__ import annotations

import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import xarray as xr  # noqa: E402
from matplotlib.colors import LogNorm  # noqa: E402

NOISE, INCL = "measurement_noise_range_variance", "orbits_1_i"


def panel(ax, da, title, log=False, vmin=None, vmax=None, fmt="{:.2g}"):
    z = da.transpose(NOISE, INCL).values
    norm = LogNorm(vmin=np.nanmin(z), vmax=np.nanmax(z)) if log else None
    im = ax.pcolormesh(np.arange(z.shape[1] + 1), np.arange(z.shape[0] + 1), z, norm=norm, cmap="viridis",
                       vmin=None if log else vmin, vmax=None if log else vmax, shading="flat")
    inc, noise = da[INCL].values, da[NOISE].values
    step = max(1, len(inc) // 5)
    ax.set_xticks(np.arange(len(inc))[::step] + 0.5, [f"{v:.0f}" for v in inc[::step]])
    ax.set_yticks(np.arange(len(noise))[::step] + 0.5, [f"{v:.0e}" for v in noise[::step]])
    ax.set_xlabel("inclination of spacecraft 2, deg")
    ax.set_ylabel("range variance, km$^2$")
    ax.set_title(title, fontsize=10)
    if z.shape[0] <= 5:
        for i in range(z.shape[0]):
            for j in range(z.shape[1]):
                ax.text(j + 0.5, i + 0.5, fmt.format(z[i, j]), ha="center", va="center", fontsize=7, color="w")
    plt.colorbar(im, ax=ax)


def main(bounds_nc: str, mc_nc: str, out: str) -> None:
    from liaison.study import StudySpec, base_scenario

    b, m = xr.open_dataset(bounds_nc, engine="scipy"), xr.open_dataset(mc_nc, engine="scipy")
    J3 = abs(base_scenario(StudySpec.model_validate_json(m.attrs["study_json"])).true_coefficients()["J3"])
    fig, axes = plt.subplots(2, 3, figsize=(15, 8.5), layout="constrained")
    panel(axes[0, 0], b.crlb_sigma_J2_rel_percent, f"bound: sigma J2 / J2, % ({b.attrs['trials']} anomaly draws)", log=True)
    panel(axes[0, 1], b.crlb_sigma_J3_rel_percent, "bound: sigma J3 / |J3|, %", log=True)
    panel(axes[0, 2], m.crlb_sigma_J3 / J3 * 100,
          "Monte Carlo cells' own bound: sigma J3 / |J3|, %", log=True)
    panel(axes[1, 0], m.convergence_rate, f"Monte Carlo: converged ({m.attrs['trials']} trials a cell)", vmin=0,
          vmax=1, fmt="{:.2f}")
    panel(axes[1, 1], m.efficiency_J3, "Monte Carlo: efficiency J3 (RMS z, all trials)", log=True)
    panel(axes[1, 2], m.J_rmse_J3 / J3 * 100, "Monte Carlo: final RMSE J3 / |J3|, %", log=True)
    fig.suptitle("vesta-j2j3: range noise x inclination of spacecraft 2 (seed 1, common random numbers)")
    fig.savefig(out, dpi=110)
    print(f"written {out}")


if __name__ == "__main__":
    main(*sys.argv[1:4])
