"""Sweeps: Monte-Carlo and grid studies of the closed loop, run by chunks, stored in Zarr and Parquet, resumable.

A sweep specification (TOML, :mod:`amv_codegen.sweep.spec`) names parameters by
their dotted path (``gains.z.kp``, ``scenario.ee_position_desired[0]``,
``payload.mass``, ``scenario.base_position0[2]``), each a list, a range or a
distribution, and a design (grid, random, Latin hypercube; seeded,
:mod:`amv_codegen.sweep.design`).  The runs are cut into chunks; each chunk
is one call of :func:`amv_codegen.sim.run_batch` (:mod:`amv_codegen.sweep.chunk`,
what a worker executes), on local threads or on a Dask cluster
(:mod:`amv_codegen.sweep.execute`).  Each finished chunk is written at once
(:mod:`amv_codegen.sweep.store`): its region of a Zarr store (through xarray,
the parameters as coordinates), its part of a Parquet table of the scalar
metrics, then its completion marker, so ``--resume`` reruns only unmarked chunks.  At the end, ``summary.json``,
``report.md`` and ``sweep.png`` (:mod:`amv_codegen.sweep.plots`).  The command
line is :mod:`amv_codegen.cli.sweep` (``amv-sweep``, ``python -m amv_codegen.sweep``).

This layer sits between the analyses and the command line.  Its storage and
cluster dependencies (``dask[distributed]``, ``xarray``, ``zarr``,
``pyarrow``) are the optional extra ``sweep``; :func:`require` names it when
one is missing, and nothing else of the package imports this layer.
"""

from __future__ import annotations

import importlib

__all__ = ["require", "EXTRA_MODULES"]

#: The modules of the ``sweep`` extra (pyproject.toml) and the distribution each comes from.
EXTRA_MODULES = {"xarray": "xarray", "zarr": "zarr", "pyarrow": "pyarrow", "pyarrow.parquet": "pyarrow",
                 "dask": "dask", "dask.array": "dask", "distributed": "dask[distributed]"}


class MissingExtra(ImportError):
    """A module of the ``sweep`` extra is not installed; the message says how to install it."""


def require(*modules: str):
    """Import ``modules`` (of :data:`EXTRA_MODULES`) and return them; :class:`MissingExtra` naming the extra otherwise."""
    out, missing = [], []
    for name in modules:
        try:
            out.append(importlib.import_module(name))
        except ImportError:
            missing.append(EXTRA_MODULES.get(name, name))
    if missing:
        raise MissingExtra(f"sweeps need the optional dependencies of the 'sweep' extra (missing: {', '.join(missing)}): "
                           "pip install 'amv-codegen[sweep]'")
    return out[0] if len(out) == 1 else tuple(out)
