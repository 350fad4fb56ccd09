"""Runtime layer: the generated model compiled and loaded (:mod:`.model`), the compiler cache
(:mod:`.compiled`), the bindings of the generated controller and rollout (:mod:`.loop`) and of the
firmware build (:mod:`.firmware`).  Never imports or runs ``derive``.
"""
