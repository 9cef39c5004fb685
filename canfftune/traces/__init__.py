"""Files that must not be lost: the trace format (:mod:`.trace`) and atomic and exclusive
writes, run folders (:mod:`.files`)."""
