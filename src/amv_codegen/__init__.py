"""amv-codegen: aerial manipulation vehicle model, generated C and hierarchical-control simulation.

The layers, lowest first (``docs/architecture.md``): :mod:`.spec` (model and
scenario files, validation), :mod:`.contract` (packed layouts, C names,
parameter mapping, constants, digest), :mod:`.laws` (the paper's control
laws), :mod:`.runtime` (compiled model and bindings), :mod:`.sim`
(closed-loop runs), :mod:`.analysis` (stability, tuning), :mod:`.cli`.

``load_model`` and ``Model`` are imported on first use, so that importing a
lower layer (as ``derive`` does with :mod:`.spec`) loads nothing above it.
"""

__all__ = ["load_model", "Model"]
__version__ = "0.1.0"


def __getattr__(name):
    if name in __all__:
        from amv_codegen.runtime import model

        return getattr(model, name)
    raise AttributeError(f"module 'amv_codegen' has no attribute {name!r}")
