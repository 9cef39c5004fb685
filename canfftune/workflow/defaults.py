"""The run's bounds the command line states in its options and help (plain numbers: the
command line shows them without loading the numerics)."""

#: at most this many refinement iterations (also the default, each only if it pays)
MAX_REFINE = 3
