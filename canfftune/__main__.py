"""`python -m canfftune`."""

from .cli import main

main(prog_name="canfftune")
