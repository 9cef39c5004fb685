"""Feedforward gains from identified mechanics, in SI (docs/method.md, "Gains").

A drive adds ``Kaff*DesAcc + KB*DesVel + Kfff*sign(DesVel) + Kc`` to its current command. In SI
each gain is the current its term must supply per unit of the desired motion, the torque of the
model term divided by the torque constant Kt [N·m/A]::

    Kaff = J  / Kt     [A per rad/s²]    (J  [kg·m²])
    KB   = B  / Kt     [A per rad/s]     (B  [N·m·s/rad])
    Kfff = Mf / Kt     [A]               (Mf [N·m], Coulomb friction)
    Kc   = Ma / Kt     [A]               (Ma [N·m], constant torque, e.g. gravity)

and the feedforward lead [s] (how far ahead DesVel/DesAcc are evaluated) cancels the current
loop's lag. Pure arithmetic on plain floats; expressing the gains in a drive's own units
(counts per sample, current counts, ...) is :class:`canfftune.drive.units.DriveUnits`' job.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class FeedforwardGains:
    """The feedforward of an axis in SI: current [A] per unit of desired acceleration
    [rad/s²] and velocity [rad/s], the Coulomb and constant currents [A], and the lead [s]
    (None: the drive has no lead parameter)."""

    kaff_a_per_rad_s2: float
    kb_a_per_rad_s: float
    kfff_a: float
    kc_a: float
    lead_s: float | None = None


def feedforward_gains(
    j_kgm2: float,
    b_nms_per_rad: float,
    mf_nm: float,
    ma_nm: float,
    kt_nm_per_a: float,
    lead_s: float | None = None,
) -> FeedforwardGains:
    """The SI gains of an axis with inertia ``j_kgm2`` [kg·m²], viscous friction
    ``b_nms_per_rad`` [N·m·s/rad], Coulomb friction ``mf_nm`` and constant torque ``ma_nm``
    [N·m] driven through the torque constant ``kt_nm_per_a`` [N·m/A]; ``lead_s`` [s] passes
    through (see the module docstring)."""
    return FeedforwardGains(
        kaff_a_per_rad_s2=j_kgm2 / kt_nm_per_a,
        kb_a_per_rad_s=b_nms_per_rad / kt_nm_per_a,
        kfff_a=mf_nm / kt_nm_per_a,
        kc_a=ma_nm / kt_nm_per_a,
        lead_s=lead_s,
    )


def paper_gains(
    j_kgm2: float,
    b_nms_per_rad: float,
    mf_nm: float,
    ma_nm: float,
    kt_nm_per_a: float,
    current_counts_per_a: float,
    position_counts_per_rev: float,
    fs_hz: float,
) -> dict[str, float]:
    """The paper's eq. 7, for comparison with its table 3 only: it measures Kaff's angle in
    revolutions and KB's velocity in rad/s, so these are not gains for a drive. Inputs in SI
    (see :func:`feedforward_gains`), the drive's current [counts/A] and position
    [counts/rev] resolution and its loop rate [Hz]."""
    k = current_counts_per_a / kt_nm_per_a
    return {
        "kaff": j_kgm2 * k * fs_hz**2 / position_counts_per_rev,
        "kb": b_nms_per_rad * k,
        "kfff": mf_nm * k,
        "kc": ma_nm * k,
    }
