"""Campaign plots (matplotlib, Agg), written into the results directory:

* ``hist_<metric>.png``: histogram of each headline metric over the successful runs, the thesis target
  marked, the fraction meeting it in the title;
* ``scatter_<metric>.png``: that metric against each dispersed parameter (failures as red crosses);
* ``trajectories.png``: every run's NED position over time (and seen from above) on the reference.
"""

from __future__ import annotations

import math

import numpy as np

from .results import ResultsDir, is_failure, is_number
from .spec import Campaign
from .targets import headline


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _fname(metric: str) -> str:
    return metric.replace(".", "_")


def plot_campaign(campaign: Campaign, records: list[dict], store: ResultsDir) -> list[str]:
    plt = _plt()
    out: list[str] = []
    root = store.root
    n = len(records)
    ok = [r for r in records if not is_failure(r)]
    bad = [r for r in records if is_failure(r)]
    title = f"{campaign.scenario}, {campaign.controller} ({campaign.feedback} feedback): {n} runs, {len(bad)} failed"

    def save(fig, name):
        fig.tight_layout()
        p = root / name
        fig.savefig(p, dpi=90)
        plt.close(fig)
        out.append(str(p))

    for t in headline(campaign.scenario):
        vals = [r["metrics"].get(t.metric) for r in ok]
        vals = [float(v) for v in vals if is_number(v)]
        if not vals and not any(is_number(r["metrics"].get(t.metric)) for r in bad):
            continue
        finite = np.array([v for v in vals if math.isfinite(v)])
        n_inf = sum(1 for v in vals if not math.isfinite(v))
        met = sum(1 for v in vals if v <= t.limit)
        fig, ax = plt.subplots(figsize=(7, 4))
        if finite.size:
            ax.hist(finite, bins=max(5, min(40, int(np.sqrt(finite.size)) * 2)), color="tab:blue", alpha=0.8)
        if math.isfinite(t.limit):
            ax.axvline(t.limit, color="red", ls="--", lw=1.5, label=f"target <= {t.limit:g} {t.units}")
            ax.legend(fontsize=8)
        extra = f", {n_inf} infinite (never settled)" if n_inf else ""
        ax.set_title(f"{t.metric}: {met}/{n} runs meet the target{extra}\n{title}", fontsize=9)
        ax.set_xlabel(f"{t.metric} ({t.units})")
        ax.set_ylabel("runs")
        ax.grid(True, alpha=0.3)
        save(fig, f"hist_{_fname(t.metric)}.png")

        params = [d.name for d in campaign.dispersions if d.dist != "same"]
        if not params:
            continue
        fig, axes = plt.subplots(1, len(params), figsize=(3.6 * len(params), 3.4), squeeze=False)
        for ax, p in zip(axes[0], params, strict=True):
            for group, style in ((ok, dict(c="tab:blue", marker="o", s=12, label="ok")),
                                 (bad, dict(c="red", marker="x", s=20, label="failed"))):
                pts = [(r["values"][p], r["metrics"].get(t.metric)) for r in group]
                pts = [(x, float(y)) for x, y in pts if is_number(y) and math.isfinite(y)]
                if pts:
                    xs, ys = zip(*pts, strict=True)
                    ax.scatter(xs, ys, **style)
            if math.isfinite(t.limit):
                ax.axhline(t.limit, color="red", ls="--", lw=1.0)
            ax.set_xlabel(p)
            ax.grid(True, alpha=0.3)
        axes[0][0].set_ylabel(f"{t.metric} ({t.units})")
        if axes[0][0].get_legend_handles_labels()[0]:
            axes[0][0].legend(fontsize=7)
        fig.suptitle(f"{t.metric} against the dispersed parameters ({title})", fontsize=9)
        save(fig, f"scatter_{_fname(t.metric)}.png")

    fig, axes = plt.subplots(2, 2, figsize=(12, 8))
    labels = ("north (m)", "east (m)", "altitude above home (m)")
    ref_drawn = False
    for r in records:
        tr = store.trajectory(r["index"])
        if tr is None:
            continue
        t, pos, ref = tr["t"], tr["pos"], tr["ref"]
        c = "red" if is_failure(r) else "tab:blue"
        a = 0.8 if is_failure(r) else max(0.08, min(0.5, 8.0 / max(n, 1)))
        for k, ax in enumerate((axes[0][0], axes[0][1], axes[1][0])):
            y = -pos[:, 2] if k == 2 else pos[:, k]
            ax.plot(t, y, color=c, lw=0.7, alpha=a)
        axes[1][1].plot(pos[:, 1], pos[:, 0], color=c, lw=0.7, alpha=a)
        if not ref_drawn:
            for k, ax in enumerate((axes[0][0], axes[0][1], axes[1][0])):
                y = -ref[:, 2] if k == 2 else ref[:, k]
                ax.plot(t, y, "k--", lw=1.2, label="reference")
            axes[1][1].plot(ref[:, 1], ref[:, 0], "k--", lw=1.2, label="reference")
            ref_drawn = True
    for k, ax in enumerate((axes[0][0], axes[0][1], axes[1][0])):
        ax.set_xlabel("time (s)")
        ax.set_ylabel(labels[k])
        ax.grid(True, alpha=0.3)
    axes[1][1].set_xlabel("east (m)")
    axes[1][1].set_ylabel("north (m)")
    axes[1][1].set_aspect("equal", adjustable="datalim")
    axes[1][1].grid(True, alpha=0.3)
    if ref_drawn:
        axes[0][0].legend(fontsize=8)
    fig.suptitle(f"all runs on the reference (failures red): {title}", fontsize=10)
    save(fig, "trajectories.png")
    return out

