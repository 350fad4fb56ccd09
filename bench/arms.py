"""Synthetic serial arms of 0..7 joints for the cost-growth tables."""

from __future__ import annotations

AXES = ([0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0])


def chain_toml(n: int) -> str:
    """A model file with the benchmark's base and ``n`` revolute joints (axes cycling y, x, z)."""
    parts = [
        f'name = "chain{n}"',
        "[base]\nmass = 2.0\ninertia = [1.24, 1.24, 2.48]",
    ]
    parent = "base"
    for i in range(n):
        parts.append(
            f'[[joint]]\nname = "j{i}"\ntype = "revolute"\nparent = "{parent}"\nchild = "l{i}"\n'
            f"origin_xyz = [{0.0 if i == 0 else 0.08}, 0.0, {-0.1 if i == 0 else 0.0}]\n"
            f"origin_rpy = [0.0, 0.0, 0.0]\naxis = {AXES[i % 3]}"
        )
        parts.append(
            f'[[link]]\nname = "l{i}"\nmass = 0.05\ncom = [0.04, 0.0, 0.0]\n'
            "inertia = [2.0e-5, 4.0e-5, 4.0e-5, 0.0, 0.0, 0.0]"
        )
        parent = f"l{i}"
    parts.append(f'[end_effector]\nparent = "{parent}"\norigin_xyz = [0.08, 0.0, 0.0]')
    return "\n\n".join(parts) + "\n"
