"""Identification, pure numpy/scipy on SI arrays: signal conditioning (:mod:`.signals`), the
least-squares fit of J, B, Mf, Ma (:mod:`.fit`), the current loop (:mod:`.current_loop`) and the
feedforward gains in SI (:mod:`.gains`). Plain floats in, frozen dataclasses out; imports no
profile and no drive."""
