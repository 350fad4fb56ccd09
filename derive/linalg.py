"""Small dense linear algebra on nested lists of SymPy expressions (no sympy.Matrix overhead)."""

from __future__ import annotations

import sympy as sp

from .program import Program

__all__ = ["matmul", "matvec", "transpose", "skew", "cross", "add", "scale", "eye", "zeros", "dot", "bind"]


def zeros(r: int, c: int) -> list:
    return [[sp.Integer(0)] * c for _ in range(r)]


def eye(n: int) -> list:
    return [[sp.Integer(1 if i == j else 0) for j in range(n)] for i in range(n)]


def matmul(a, b) -> list:
    n, m, p = len(a), len(b), len(b[0]) if b else 0
    return [[sp.Add(*[a[i][k] * b[k][j] for k in range(m)]) for j in range(p)] for i in range(n)]


def matvec(a, v) -> list:
    return [sp.Add(*[a[i][k] * v[k] for k in range(len(v))]) for i in range(len(a))]


def transpose(a) -> list:
    return [list(col) for col in zip(*a)] if a else []


def add(a, b) -> list:
    if a and isinstance(a[0], list):
        return [[x + y for x, y in zip(ra, rb)] for ra, rb in zip(a, b)]
    return [x + y for x, y in zip(a, b)]


def scale(s, a) -> list:
    if a and isinstance(a[0], list):
        return [[s * x for x in row] for row in a]
    return [s * x for x in a]


def dot(a, b) -> sp.Expr:
    return sp.Add(*[x * y for x, y in zip(a, b)])


def skew(v) -> list:
    x, y, z = v
    return [[sp.Integer(0), -z, y], [z, sp.Integer(0), -x], [-y, x, sp.Integer(0)]]


def cross(a, b) -> list:
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def bind(prog: Program, a, prefix: str = "v"):
    """Bind every entry of a vector or matrix to placeholders."""
    if a and isinstance(a[0], list):
        return prog.matrix(a, prefix)
    return prog.vector(a, prefix)
