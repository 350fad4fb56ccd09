"""Command-line front ends, the only layer that runs derive.

``amv-sim`` (:mod:`.sim`; ``--batch``: :mod:`.batch`), ``amv-stability``
(:mod:`.stability`) and ``amv-tune`` (:mod:`.tune`), each also
``python -m amv_codegen.cli.<name>``; :mod:`.common` holds what they share:
exit statuses, the one-line error and the argument parser that reports with it.
"""
