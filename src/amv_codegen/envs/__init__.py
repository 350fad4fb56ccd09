"""Reinforcement-learning environments of the generated models (the ``[rl]`` extra: Gymnasium), docs/rl.md.

Importing this package registers ``amv_codegen/Reach-v0`` with Gymnasium, so that
``gymnasium.make_vec("amv_codegen/Reach-v0", num_envs=N)`` builds a :class:`ReachVectorEnv` (all N stepped
in one C call) and ``gymnasium.make("amv_codegen/Reach-v0")`` a :class:`ReachEnv`.  Without importing it
first, name the module in the id: ``gymnasium.make("amv_codegen.envs:amv_codegen/Reach-v0")``
(Gymnasium 1.x reads no plugin entry points).
"""

from __future__ import annotations

from amv_codegen.envs.reach import ACTION_NAMES, ReachEnv, ReachVectorEnv, gymnasium, observation_names

__all__ = ["REACH_ID", "ReachEnv", "ReachVectorEnv", "observation_names", "ACTION_NAMES"]

#: The registered id of the reach task.
REACH_ID = "amv_codegen/Reach-v0"

# without Gymnasium (the `rl` extra) the package still imports; building an environment names the extra
if gymnasium is not None and REACH_ID not in gymnasium.registry:
    gymnasium.register(REACH_ID, entry_point="amv_codegen.envs.reach:ReachEnv",
                       vector_entry_point="amv_codegen.envs.reach:ReachVectorEnv")
