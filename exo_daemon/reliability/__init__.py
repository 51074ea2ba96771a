"""Reliability (docs/reliability.md): the fault-matrix report (:mod:`.report`) and the soak benchmark (:mod:`.soak`)."""
