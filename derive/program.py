"""A straight-line symbolic program: ordered SymPy definitions with forward-mode derivatives.

Every intermediate quantity (a rotation entry, a mass-matrix entry, a
derivative of one) is bound to a fresh placeholder symbol whose definition is a
*small* expression of inputs and earlier placeholders.  Derivatives are taken
through the program by the chain rule (``d v / d x = sum_w d def(v)/d w * d w/d x``),
one placeholder at a time, so nothing is ever expanded into a large tree and
no ``simplify`` is needed: expression size is controlled by construction.

sin/cos of an angle are placeholders with the derivative rules
``d sin(a) = cos(a) da``, ``d cos(a) = -sin(a) da``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import sympy as sp

__all__ = ["Program", "num"]


def num(v: float) -> sp.Expr:
    """A float as a SymPy number, with exact 0, 1 and -1 so structure survives."""
    v = float(v)
    if v == 0.0:
        return sp.Integer(0)
    if v == 1.0:
        return sp.Integer(1)
    if v == -1.0:
        return sp.Integer(-1)
    if v == int(v) and abs(v) < 2**31:
        return sp.Integer(int(v))
    return sp.Float(v)


def _diff(e: sp.Expr, w: sp.Symbol) -> sp.Expr:
    """``d e / d w`` for the sums, products and powers placeholders are made of; sympy.diff otherwise.

    The same sum and product rules as SymPy's, without its Derivative
    machinery, which dominates the derivation time of the Christoffel symbols.
    """
    if e == w:
        return sp.Integer(1)
    if w not in e.free_symbols:
        return sp.Integer(0)
    if e.is_Add:
        return sp.Add(*[_diff(a, w) for a in e.args])
    if e.is_Mul:
        args = e.args
        terms = []
        for i, a in enumerate(args):
            if w in a.free_symbols:
                terms.append(sp.Mul(*args[:i], _diff(a, w), *args[i + 1:]))
        return sp.Add(*terms)
    if e.is_Pow and e.exp.is_Number:
        return e.exp * e.base ** (e.exp - 1) * _diff(e.base, w)
    return sp.diff(e, w)


@dataclass
class Program:
    """Ordered definitions ``placeholder := expr`` over a set of input symbols."""

    inputs: list[sp.Symbol] = field(default_factory=list)
    defs: list[tuple[sp.Symbol, sp.Expr]] = field(default_factory=list)
    _def_of: dict = field(default_factory=dict)
    _deps: dict = field(default_factory=dict)
    _trig: dict = field(default_factory=dict)  # sin/cos placeholder -> (angle, kind)
    _dcache: dict = field(default_factory=dict)
    _pcache: dict = field(default_factory=dict)  # expr -> [(symbol, d expr / d symbol)], shared by every direction
    _counter: int = 0
    _by_expr: dict = field(default_factory=dict)
    _tangents: dict = field(default_factory=dict)  # direction symbol -> {input: rate}

    # ------------------------------------------------------------------ building
    def input(self, name: str) -> sp.Symbol:
        s = sp.Symbol(name, real=True)
        self.inputs.append(s)
        self._deps[s] = frozenset([s])
        return s

    def deps(self, expr) -> frozenset:
        """The input symbols an expression depends on."""
        expr = sp.sympify(expr)
        out: set = set()
        for s in expr.free_symbols:
            out |= self._deps[s]
        return frozenset(out)

    def define(self, expr, prefix: str = "v") -> sp.Expr:
        """Bind ``expr`` to a placeholder (numbers and bare symbols pass through)."""
        expr = sp.sympify(expr)
        if expr.is_Number or expr.is_Symbol:
            return expr
        if expr.could_extract_minus_sign() and (-expr).is_Symbol:
            return expr
        hit = self._by_expr.get(expr)
        if hit is not None:
            return hit
        self._counter += 1
        s = sp.Symbol(f"{prefix}{self._counter}", real=True)
        self.defs.append((s, expr))
        self._def_of[s] = expr
        self._deps[s] = self.deps(expr)
        self._by_expr[expr] = s
        return s

    def trig(self, angle: sp.Symbol) -> tuple[sp.Symbol, sp.Symbol]:
        """Placeholders for ``(sin(angle), cos(angle))``."""
        s = self.define(sp.sin(angle), prefix=f"s_{angle.name}_")
        c = self.define(sp.cos(angle), prefix=f"c_{angle.name}_")
        self._trig[s] = (angle, "sin", c)
        self._trig[c] = (angle, "cos", s)
        return s, c

    def matrix(self, rows, prefix: str = "v") -> list[list[sp.Expr]]:
        return [[self.define(e, prefix) for e in row] for row in rows]

    def vector(self, items, prefix: str = "v") -> list[sp.Expr]:
        return [self.define(e, prefix) for e in items]

    # --------------------------------------------------------------- derivatives
    def direction(self, name: str, rates: dict) -> sp.Symbol:
        """A direction for directional derivatives: ``d(input)/d(direction) = rates[input]``.

        ``prog.d(expr, direction)`` is then ``sum_k d expr / d x_k * rates[x_k]``
        in one forward pass (e.g. ``dA/dt`` along ``dchi``) instead of one pass per ``x_k``.
        """
        t = sp.Symbol(name, real=True)
        self._tangents[t] = dict(rates)
        return t

    def _depends(self, s, x) -> bool:
        deps = self._deps.get(s, ())
        if x in self._tangents:
            return any(k in deps for k in self._tangents[x])
        return x in deps

    def d_symbol(self, s: sp.Symbol, x: sp.Symbol) -> sp.Expr:
        """``d s / d x`` for an input or placeholder ``s`` and an input or direction ``x``."""
        if s == x:
            return sp.Integer(1)
        if x in self._tangents and s in self._tangents[x]:
            return sp.sympify(self._tangents[x][s])
        if not self._depends(s, x):
            return sp.Integer(0)
        key = (s, x)
        hit = self._dcache.get(key)
        if hit is not None:
            return hit
        if s in self._trig:
            angle, kind, partner = self._trig[s]
            out = self.d_expr(angle, x) * (partner if kind == "sin" else -partner)
            out = self.define(out, prefix="d")
        elif s in self._def_of:
            out = self.define(self.d_expr(self._def_of[s], x), prefix="d")
        else:  # an independent input other than x
            out = sp.Integer(0)
        self._dcache[key] = out
        return out

    def _partials(self, expr: sp.Expr) -> list:
        """``[(w, d expr / d w)]`` over the symbols of ``expr`` (by name), computed once per expression.

        The Christoffel symbols differentiate the same program along every
        chi_k: the partials of each definition do not depend on the direction.
        """
        hit = self._pcache.get(expr)
        if hit is None:
            hit = [(w, None) for w in sorted(expr.free_symbols, key=lambda s: s.name)]
            self._pcache[expr] = hit
        return hit

    def d_expr(self, expr, x: sp.Symbol) -> sp.Expr:
        """``d expr / d x`` by the chain rule over the placeholders ``expr`` mentions."""
        expr = sp.sympify(expr)
        total = sp.Integer(0)
        parts = self._partials(expr)
        for k, (w, dw_expr) in enumerate(parts):
            if not self._depends(w, x):
                continue
            dw = self.d_symbol(w, x)
            if dw == 0:
                continue
            if dw_expr is None:
                dw_expr = _diff(expr, w)
                parts[k] = (w, dw_expr)
            total += dw_expr * dw
        return total

    def d(self, expr, x: sp.Symbol, prefix: str = "d") -> sp.Expr:
        """``d expr / d x`` bound to a placeholder."""
        return self.define(self.d_expr(expr, x), prefix=prefix)

    # ------------------------------------------------------------------ numerics
    def evaluate(self, values: dict, wanted) -> list[float]:
        """Evaluate expressions numerically in Python floats (the SymPy reference).

        ``values`` maps every input symbol to a float.
        """
        env = {s: float(v) for s, v in values.items()}
        for s, e in self.defs:
            env[s] = float(e.xreplace({k: sp.Float(v, 30) for k, v in env.items() if k in e.free_symbols}).evalf(30))
        return [float(sp.sympify(w).xreplace({k: sp.Float(env[k], 30) for k in sp.sympify(w).free_symbols})) for w in wanted]
