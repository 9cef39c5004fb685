"""Cyclic synchronous position over PDOs: set-up, stream, frames, upstream gains, the path."""
