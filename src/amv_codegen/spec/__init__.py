"""Specification layer: model files, scenarios, gains, limits and integrators, parsed and validated.

Imports nothing else of the package.  :mod:`.model` (the vehicle: base,
joints, links, end effector), :mod:`.config` (gains, scenario, limits,
controller options), :mod:`.integrators` (the integrator registry).
"""
