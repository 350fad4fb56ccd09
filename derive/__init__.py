"""Symbolic derivation of the AMV model (SymPy -> CasADi -> C).

Run as ``python -m derive MODEL.toml --out DIR`` from the repository root.
Never imported at simulation time.
"""
