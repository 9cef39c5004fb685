"""Motion planning, pure numpy on SI units: jerk-limited S-curve moves (:mod:`.scurve`), sampled
trajectories (:mod:`.trajectory`), the test program and its limit check (:mod:`.program`), and a
program designed from the limits alone (:mod:`.design`)."""
