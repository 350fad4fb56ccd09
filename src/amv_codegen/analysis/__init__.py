"""Analysis layer: stability of the closed loop (:mod:`.stability`) and gain tuning (:mod:`.tune`)."""
