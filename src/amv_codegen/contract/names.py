"""C symbol names of a generated model: the one place that builds them.

A model called ``pelican_2dof`` has C symbols ``amv_pelican_2dof_<function>``
and macros ``AMV_PELICAN_2DOF_<NAME>``.  The generator, the runtime's
bindings and the firmware build all take their names from here.

The mapping is injective: a model name (:data:`amv_codegen.spec.model.NAME_PATTERN`)
is ASCII letters and digits in runs joined by single ``_`` or ``-``, so ``-``
can be written as ``__``, which no name contains (``a-b`` -> ``a__b``,
``a_b`` -> ``a_b``).
"""

from __future__ import annotations

__all__ = ["c_identifier", "c_prefix", "macro_prefix", "symbol"]


def c_identifier(model_name: str) -> str:
    """The model name as it appears inside C identifiers (``-`` becomes ``__``, see the module docstring)."""
    return str(model_name).replace("-", "__")


def c_prefix(model_name: str) -> str:
    """``amv_<model>_``: the prefix of every C function and type of the model."""
    return f"amv_{c_identifier(model_name)}_"


def macro_prefix(model_name: str) -> str:
    """``AMV_<MODEL>_``: the prefix of every C macro of the model."""
    return c_prefix(model_name).upper()


def symbol(model_name: str, function: str) -> str:
    """The C symbol of ``function`` (``"forward_dynamics"`` -> ``amv_<model>_forward_dynamics``)."""
    return c_prefix(model_name) + function
