"""The report's figures of the worked example: the record's force against the fitted model,
and the residuals in units of the force noise, with a zoom on the ramp.

    rheobatch fit --record examples/gel-disc/gel-disc.csv --scene examples/gel-disc/disc.toml \\
        --fix gamma=0.45 --tare fit --tare-drift --mesh-check --out examples/gel-disc/fit.parquet --overwrite
    python examples/gel-disc/figures.py       # writes examples/gel-disc/fit.png
"""
from pathlib import Path

import numpy as np
import pandas as pd

from rheobatch import experiment as X
from rheobatch import figures as fg

HERE = Path(__file__).resolve().parent


def main():
    row = pd.read_parquet(HERE / "fit.parquet").iloc[0]
    ex = X.load(HERE / "disc.toml", {"files": ["gel-disc.csv"], "tare": "fit", "tare_drift": True})
    names = [c[:-4] for c in row.index if c.endswith("_hat")]
    values = {n: float(row[f"{n}_hat"]) for n in names}
    t = ex.data.times
    model = X._model_at(ex.scene, t, values)  # the quarter's force, without the tare
    tare = X.Tare(t, ex.data.forces[:, 0], drift=True)
    fitted = tare.apply(model)[:, 0] * ex.factor  # with the fitted offset and drift, whole specimen
    data = ex.data.forces[:, 0] * ex.factor
    sigma = float(row["sigma_force_N"]) * ex.factor
    fig, axes = fg.figure(3, 1, size=(7.0, 8.0))
    axes = axes[:, 0]
    for ax, (a, b), title in ((axes[0], (0, t[-1]), "the whole record"), (axes[1], (0, 3.0), "the ramp")):
        sel = (t >= a) & (t <= b)
        ax.plot(t[sel], 1e3 * data[sel], ".", ms=2, color="0.6", label="record (load cell, not tared)")
        ax.plot(t[sel], 1e3 * fitted[sel], "-", lw=1.2, color="C0", label="fitted model + fitted tare")
        ax.set_xlabel("t [s] from contact")
        ax.set_ylabel("force [mN]")
        ax.set_title(title)
        fg.mark_phases(ax, _phases(ex.scene.protocol.table, b), float(b))
        ax.legend(loc="lower right", fontsize=8)
    r = (data - fitted) / sigma
    axes[2].plot(t, r, ".", ms=2, color="C3")
    axes[2].axhline(0, color="k", lw=0.8)
    axes[2].set_xlabel("t [s] from contact")
    axes[2].set_ylabel("residual / noise")
    axes[2].set_title(f"residuals: rms {np.sqrt(np.mean(r ** 2)):.2f}, lag-1 autocorrelation "
                      f"{np.sum(r[1:] * r[:-1]) / np.sum(r * r):.2f}")
    print("\n".join(fg.save(fig, HERE / "fit.png")))


def _phases(tab, t_end):
    """The Table's named phases (each a run of pieces) that start before t_end."""
    out = []
    for name in dict.fromkeys(tab.names):
        ks = [k for k in range(tab.n) if tab.names[k] == name]
        t0, t1 = float(tab.t[ks[0]]), float(tab.t[ks[-1] + 1])
        if t0 < t_end:
            out.append(dict(name=name, t0=t0, duration=t1 - t0))
    return out


if __name__ == "__main__":
    main()
