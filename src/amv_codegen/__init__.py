"""amv-codegen: aerial manipulation vehicle model, generated C and hierarchical-control simulation."""

from .model import Model, load_model

__all__ = ["load_model", "Model"]
__version__ = "0.1.0"
