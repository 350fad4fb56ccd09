"""Contract layer: what the generator and the runtime must agree on, with one home each.

:mod:`.layouts` (packed double-array layouts and log fields), :mod:`.params`
(gains/limits -> C parameters), :mod:`.names` (C symbol names),
:mod:`.constants` (numerical constants of the Python and C paths),
:mod:`.signatures` (inputs and outputs of the generated functions),
:mod:`.digest` (a digest of all of it, recorded in every generated MANIFEST).
Imports only :mod:`amv_codegen.spec`.
"""
