"""The drive over CANopen: typed objects (:mod:`.objects`), a node's SDO channel and identity
(:mod:`.node`), the CiA 402 state machine (:mod:`.cia402`), every SI <-> drive unit factor
(:mod:`.units`), the profile's drive (:mod:`.drive`), its gains (:mod:`.gains`), its program
table and recorder (:mod:`.table`), recordings and their SI traces (:mod:`.recording`)."""
