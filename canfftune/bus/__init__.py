"""The CAN bus and the CANopen network (:mod:`.network`), the one SDO exchange policy
(:mod:`.sdo`), the clock every wait uses (:mod:`.clock`), and ``--sim``'s simulated bus
(:mod:`.simulated`). Knows nothing of drives."""
