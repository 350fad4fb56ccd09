"""``sweep.png``: success rate and metric distributions against each parameter of a finished sweep.

One column per parameter (a vector parameter: its first component), one row
per quantity: the fraction of ok runs in 10 equal bins of the parameter,
then a scatter of each kept metric of :data:`PLOTTED` over the ok runs (a
run that never settles has no ``time_to_1cm`` point).  Read from the Parquet
table, so it costs one pass over the scalar metrics.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from amv_codegen.spec import files
from amv_codegen.sweep.spec import SCALAR_METRICS

__all__ = ["plot_sweep", "PLOTTED", "FIGURE"]

FIGURE = "sweep.png"
#: Metrics drawn against the parameters, when kept.
PLOTTED = ("final_ee_pos_err", "time_to_1cm", "peak_tilt", "saturated_fraction")
#: At most this many points per scatter (a random subset, seeded, beyond it).
MAX_POINTS = 20_000


def plot_sweep(plan, table, path: str | Path) -> Path:
    """Draw the figure of a sweep's metrics table (a pyarrow Table) into ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = {n: table.column(n).to_numpy(zero_copy_only=False) for n in table.column_names}
    ok = np.asarray(cols["ok"], dtype=bool)
    run = np.asarray(cols["run"], dtype=np.int64)
    params = [(b.path, (v if v.ndim == 1 else v[:, 0])[run]) for b, v in zip(plan.bindings, plan.values)]
    metrics = [m for m in PLOTTED if m in cols]
    idx = np.arange(run.size)
    if idx.size > MAX_POINTS:
        idx = np.sort(np.random.default_rng(0).choice(idx.size, MAX_POINTS, replace=False))
    fig, axes = plt.subplots(1 + len(metrics), len(params), figsize=(3.2 * len(params), 2.4 * (1 + len(metrics))),
                             squeeze=False, sharex="col")
    for c, (name, x) in enumerate(params):
        ax = axes[0, c]
        edges = np.unique(np.linspace(x.min(), x.max(), 11)) if x.max() > x.min() else np.array([x.min(), x.min() + 1])
        which = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, edges.size - 2)
        rate = [ok[which == k].mean() if np.any(which == k) else np.nan for k in range(edges.size - 1)]
        ax.step(edges, rate + rate[-1:], where="post")
        ax.set_ylim(-0.05, 1.05)
        ax.set_title(name, fontsize=9)
        if c == 0:
            ax.set_ylabel("ok fraction")
        for r, m in enumerate(metrics, start=1):
            ax = axes[r, c]
            sel = idx[ok[idx]]
            ax.plot(x[sel], np.asarray(cols[m], dtype=float)[sel], ".", ms=2, alpha=0.5)
            if c == 0:
                ax.set_ylabel(f"{m} ({SCALAR_METRICS[m][0]})", fontsize=8)
        axes[-1, c].set_xlabel(name, fontsize=8)
    fig.suptitle(f"sweep {plan.spec.name}: {int(ok.sum())} of {ok.size} runs ok", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    try:  # an exclusive fresh temporary, renamed: never written through a planted link
        files.write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=90, format="png"))
    finally:
        plt.close(fig)
    return path
