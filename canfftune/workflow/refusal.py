"""The one line of a proof that did not pass (:class:`~.validation.Proof`), with the numbers."""

from __future__ import annotations

import math

from ..errors import ValidationError
from ..identify.trust import failures
from .tracking import ratio_text
from .validation import MIN_SHARE, PROVEN_J_SHARE, Proof


def refusal(proof: Proof) -> ValidationError:
    """The one line of a proof that did not pass, with the numbers."""
    t = proof.used
    if proof.j_off is not None and not proof.j_off <= PROVEN_J_SHARE:
        why = (
            f"the identification is not trusted ({failures(proof.covers)})"
            if proof.covers
            else "the capture is slower than the drive's loop (its ripple biases the fit's J)"
        )
        off = (
            "could not be estimated"
            if math.isinf(proof.j_off)
            else f"is off by at least {100 * proof.j_off:.2g} %"
        )
        return ValidationError(
            f"{why} and the tracking error does not prove J: J of the kept gains {off} (at most "
            f"{100 * PROVEN_J_SHARE:g} %; refinement: {proof.stopped}); the old gains were "
            "restored"
        )
    peak, expected = t.judged
    what = " (what the gains left around the host's glitches)" if t.on_gains_left else ""
    if not peak < proof.peak_before_counts:
        return ValidationError(
            f"the new gains did not reduce the tracking error (peak "
            f"{proof.peak_before_counts:.1f} -> {peak:.1f} counts{what}); the old gains "
            "were restored"
        )
    return ValidationError(
        f"the validation cut the peak tracking error {ratio_text(proof.measured_ratio)} "
        f"({proof.peak_before_counts:.4g} -> {peak:.4g} counts{what}), the prediction "
        f"{ratio_text(proof.predicted_ratio)} ({expected:.4g} counts): share "
        f"{proof.share:.3g} < {MIN_SHARE:g}; the old gains were restored"
    )
