"""Designs of a sweep: the full grid, random sampling and Latin-hypercube sampling (seeded, numpy only).

Random and Latin-hypercube designs first draw points ``u`` of the unit cube
``[0, 1)^P`` (one column per parameter), then map each column through its
parameter's quantile function (:meth:`Parameter.quantile`): a list picks
the entry ``floor(u * len)``, a range or a uniform distribution is
``low + u (high - low)``, a log-uniform one ``exp(log low + u log(high / low))``,
a normal one ``mean + std Phi^-1(u)`` (truncated to ``[low, high]`` when they
are given, by mapping ``u`` into ``[Phi(low), Phi(high)]``).

Latin hypercube (McKay, Beckman & Conover 1979): each column is a random
permutation of the ``N`` strata ``[k/N, (k+1)/N)`` with one uniform point
in each, so every parameter's marginal is stratified into ``N`` equal
slices.  The draws come from one ``numpy.random.default_rng(seed)`` in a
fixed order, so a design is a function of (spec, seed) alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np

__all__ = ["Parameter", "DESIGNS", "KINDS", "unit_samples", "grid_values", "design_values"]

#: The designs a sweep specification may name.
DESIGNS = ("grid", "random", "lhs")
#: How a parameter's values are given.
KINDS = ("values", "range", "uniform", "normal", "log-uniform")

#: Probabilities are kept within [EPS, 1 - EPS] before the normal quantile (u = 0 has probability 2^-53 but
#: would map to -inf): a normal draw therefore lies within about 8.2 std of its mean.
EPS = 2.0 ** -53


@dataclass(frozen=True)
class Parameter:
    """One swept parameter, validated (:func:`amv_codegen.sweep.spec.load_sweep_spec` builds them).

    Attributes
    ----------
    path : str
        Dotted path with an optional component index: ``"gains.z.kp"``, ``"gains.xy.kp[0]"``.
    kind : str
        One of :data:`KINDS`.
    values : tuple
        ``kind == "values"``: the entries (numbers, or equal-length lists of numbers for a vector path).
    low, high : float
        ``range``/``uniform``/``log-uniform``: the interval; ``normal``: optional truncation (+-inf when none).
    num : int
        ``range`` in a grid design: the number of points (linearly or, with ``log``, geometrically spaced).
    log : bool
        ``range`` spaced (grid) or sampled (random, lhs) on a log scale.
    mean, std : float
        ``normal``.
    """

    path: str
    kind: str
    values: tuple = ()
    low: float = -math.inf
    high: float = math.inf
    num: int = 0
    log: bool = False
    mean: float = 0.0
    std: float = 1.0

    @property
    def size(self) -> int:
        """Components of one value: 1 for a number, ``k`` for a list of ``k``-vectors."""
        if self.kind == "values" and isinstance(self.values[0], tuple):
            return len(self.values[0])
        return 1

    def quantile(self, u: np.ndarray) -> np.ndarray:
        """The parameter at unit-cube coordinates ``u`` (shape (N,)): shape (N,) or (N, size)."""
        u = np.asarray(u, dtype=float)
        if self.kind == "values":
            table = np.asarray(self.values, dtype=float)
            idx = np.minimum((u * len(self.values)).astype(np.int64), len(self.values) - 1)
            return table[idx]
        if self.kind in ("range", "uniform", "log-uniform"):
            if self.log or self.kind == "log-uniform":
                a, b = math.log(self.low), math.log(self.high)
                return np.exp(a + u * (b - a))
            return self.low + u * (self.high - self.low)
        dist = NormalDist(self.mean, self.std)
        lo = dist.cdf(self.low) if math.isfinite(self.low) else 0.0
        hi = dist.cdf(self.high) if math.isfinite(self.high) else 1.0
        p = np.clip(lo + u * (hi - lo), max(lo, EPS), min(hi, 1.0 - EPS))
        return np.array([dist.inv_cdf(float(x)) for x in p], dtype=float)

    def grid(self) -> np.ndarray:
        """The points of the parameter in a grid design: shape (k,) or (k, size)."""
        if self.kind == "values":
            return np.asarray(self.values, dtype=float)
        if self.kind == "range":
            if self.log:
                return np.geomspace(self.low, self.high, self.num)
            return np.linspace(self.low, self.high, self.num)
        raise ValueError(f"{self.path}: a {self.kind} distribution has no grid")


def unit_samples(design: str, n: int, p: int, seed: int) -> np.ndarray:
    """``n`` points of ``[0, 1)^p``, shape (n, p): independent uniform (``random``) or a Latin hypercube (``lhs``)."""
    rng = np.random.default_rng(seed)
    if design == "random":
        return rng.random((n, p))
    if design == "lhs":
        u = np.empty((n, p))
        for j in range(p):  # one column at a time: a parameter's strata do not depend on the others' count
            u[:, j] = (rng.permutation(n) + rng.random(n)) / n
        return u
    raise ValueError(f"unit_samples: design {design!r} is not sampled")


def grid_values(params: tuple) -> tuple[int, list[np.ndarray]]:
    """The full-factorial grid: ``(N, [values of each parameter, shape (N,) or (N, size)])``.

    The first parameter varies slowest (``numpy.meshgrid(indexing="ij")`` order).
    """
    axes = [p.grid() for p in params]
    shape = tuple(len(a) for a in axes)
    n = int(np.prod(shape)) if shape else 0
    idx = np.indices(shape).reshape(len(shape), -1) if shape else np.zeros((0, 0), dtype=int)
    return n, [a[i] for a, i in zip(axes, idx)]


def design_values(design: str, params: tuple, *, runs: int, seed: int) -> tuple[int, list[np.ndarray]]:
    """Every run's parameter values: ``(N, [shape (N,) or (N, size) per parameter])``."""
    if design == "grid":
        return grid_values(params)
    u = unit_samples(design, runs, len(params), seed)
    return runs, [p.quantile(u[:, j]) for j, p in enumerate(params)]
