"""Safe before it moves: the probe move, and the test program and validation move made to fit
what it measured.

:func:`play_probe` plays a small, slow out-and-back (:mod:`canfftune.planning.probe`) on the
run's motion path; :func:`analyse_probe` fits a rough J, B, Mf, Ma with their standard errors
from it, with the peak current and following error it measured. :func:`fit_programs` predicts
from that fit the peak current (:mod:`canfftune.identify.predict`, +20 %) and the peak
following error (the probe's, scaled by the torque the loop must build up) of the test program
and of the validation move; a move over ``[limits] current_a`` or ``following_error_rad`` gets
its acceleration (and jerk: the jerk phases keep their length) lowered first, then its speed,
or the run is refused before the main motion with the numbers
(:class:`~canfftune.errors.SafetyLimitError`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..config.objects import RecorderChannel
from ..config.profile import Limits, Profile
from ..drive.drive import Drive
from ..drive.recording import Recording
from ..errors import IdentificationError, SafetyLimitError
from ..identify.current_loop import CurrentLoop
from ..identify.fit import Identification, fit_axis
from ..identify.loop import LoopResponse, fit_loop_response, needed_torque
from ..identify.predict import MARGIN, dynamic_torque_peak_nm, peak_current_bound_a
from ..identify.signals import FloatArray
from ..identify.trust import MAX_INVALID_SHARE, excess_invalid_share
from ..motion.path import Guard, MotionPath, Move, Reporter
from ..planning.design import MoveSpec
from ..planning.probe import plan_probe, scaled_move
from ..planning.scurve import MoveLimits
from ..planning.trajectory import Trajectory
from ..traces.trace import Trace
from .analysis import capture_settings, probe_current_loop, trace_velocity
from .checks import plan_programs
from .tracking import undisturbed

#: what the probe records: the identification's channels but the velocity (the fit takes the
#: position's central difference)
PROBE_CHANNELS: tuple[RecorderChannel, ...] = (
    "position_demand",
    "position_actual",
    "current_command",
    "current_actual",
)
#: of those, what the probe uses where a path can leave out the rest: the fit and the loop
#: response take the measured current, the current loop both (the test program then records
#: the measured current only, where the probe identified the loop precisely)
PROBE_NEEDED: tuple[RecorderChannel, ...] = (
    "position_demand",
    "position_actual",
    "current_command",
    "current_actual",
)

#: the lowest share of its acceleration, then of its speed, a move is scaled to
MIN_SHARE = 0.2
#: bisection steps of a share (1/2**10 of the range)
SHARE_STEPS = 10
#: a scaled test program keeps at least this long a cruise in each move [s]
MIN_CRUISE_S = 0.05


@dataclass(frozen=True)
class ProbeResult:
    """What the probe move measured: the rough mechanics (SI, with standard errors), the
    peak |current| [A] and |following error| [rad] recorded, the probe's trajectory and how
    long it took [s]."""

    ident: Identification
    peak_current_a: float
    peak_error_rad: float
    traj: Trajectory
    duration_s: float
    #: the loop's response from torque to following error fitted on the probe (None: no stable
    #: model explains it; the following error is then predicted from the probe's peak)
    loop: LoopResponse | None = None
    #: the current loop identified from the probe's command and measured current (source
    #: "probe"; None: the probe recorded no command, or they do not identify it)
    current_loop: CurrentLoop | None = None

    def describe(self) -> str:
        """One line with the probe's figures."""
        i = self.ident
        return (
            f"probe: J {i.j_kgm2.value:.3g} ± {i.j_kgm2.stderr:.2g} kg·m², B "
            f"{i.b_nms_per_rad.value:.3g} ± {i.b_nms_per_rad.stderr:.2g} N·m·s/rad, Mf "
            f"{i.mf_nm.value:.3g} ± {i.mf_nm.stderr:.2g} N·m, Ma {i.ma_nm.value:.3g} ± "
            f"{i.ma_nm.stderr:.2g} N·m; peak current {self.peak_current_a:.3g} A, peak "
            f"following error {self.peak_error_rad:.3g} rad"
        )


def play_probe(
    drive: Drive, path: MotionPath, ui: Reporter, lim: Limits
) -> tuple[Trajectory, Recording]:
    """Play the probe move within ``lim`` on ``path`` (the feedforward gains already zeroed)
    and disable the drive: the probe's trajectory and its recording (drive units)."""
    fs = drive.profile.scaling.fs_hz
    csp = drive.profile.csp or {}  # the CSP path captures at its cycle rate
    probe = plan_probe(
        lim.travel_rad,
        MoveLimits(lim.velocity_rad_s, lim.acceleration_rad_s2, lim.jerk_rad_s3),
        fs,
        min(fs, float(csp.get("cycle_hz", fs))),
        lim.following_error_rad,
    )
    ui.step(probe.describe())
    guard = Guard(lim.current_a, lim.following_error_rad)
    # a loop that lags behind its demand falls back at most the distance moved (plan_probe)
    reach_rad = float(np.max(np.abs(probe.traj.position_rad - probe.traj.position_rad[0])))
    move = Move(
        probe.traj,
        PROBE_CHANNELS,
        "probe move",
        True,
        PROBE_NEEDED,
        guard=guard,
        max_invalid_share=MAX_INVALID_SHARE,  # recorded again where the host spoilt more
    )
    rec = path.play(dataclasses.replace(move, error_rad=reach_rad), ui)
    drive.disable()
    return probe.traj, rec


def spoilt_probe(valid: FloatArray | None) -> IdentificationError | None:
    """Why the probe's recording (``valid``: its valid column) cannot be used, where more of
    its samples are invalid than an identification trusts (None: it can be). Its rough fit may
    still pass there, but the loop response fitted between the gaps is loose at its slow end,
    which the longer test program reaches: on a loaded host a 1 s probe with 12 % invalid
    predicted 4.5 rad of following error for a test program a clean probe puts at 1.9 rad
    (:data:`MAX_MODEL_OVER_SCALED` bounds what is left)."""
    share = excess_invalid_share(valid)
    if share is None:
        return None
    return IdentificationError(
        f"the probe move cannot be used: {100 * share:.1f} % of its samples are invalid, more "
        f"than the {100 * MAX_INVALID_SHARE:g} % an identification trusts (setpoints that left "
        "the host too late for their SYNC); run at a lower cycle rate ([csp] cycle_hz) or on "
        "a less loaded host"
    )


def analyse_probe(drive: Drive, traj: Trajectory, rec: Recording, lim: Limits) -> ProbeResult:
    """The probe's recording ``rec`` of ``traj`` fitted; SafetyLimitError if the fit says that
    even the probe needs more than the current limit (the bound of
    :func:`~canfftune.identify.predict.peak_current_bound_a`: one sample's current after a
    glitch does not refuse the run), IdentificationError if it cannot be used
    (:func:`spoilt_probe`) or fitted."""
    prof = drive.profile
    kt = prof.scaling.kt_nm_per_a
    trace = drive.to_trace(rec, {})
    currents = [trace.get(c) for c in ("current_a", "current_cmd_a")]
    peak_a = max(float(np.max(np.abs(c), initial=0.0)) for c in currents if c is not None)
    demand, actual = trace.get("position_demand_rad"), trace.get("position_rad")
    err = 0.0 if demand is None or actual is None else float(np.max(np.abs(demand - actual)))
    settings = dataclasses.replace(capture_settings(prof, rec.fs_hz)[0], rough=True)
    spoilt = spoilt_probe(trace.get("valid"))
    if spoilt is not None:
        raise spoilt
    velocity, _ = trace_velocity(trace)
    try:
        ident, _ = fit_axis(
            trace.fs_hz,
            velocity,
            kt,
            current_a=trace.get("current_a"),
            current_cmd_a=trace.get("current_cmd_a"),
            settings=settings,
            valid=trace.get("valid"),
        )
    except IdentificationError as e:
        raise IdentificationError(f"the probe move cannot be fitted ({e})") from e
    res = ProbeResult(
        ident,
        peak_a,
        err,
        traj,
        traj.duration_s,
        _probe_loop(trace, traj, ident, kt),
        probe_current_loop(trace, trace.fs_hz),
    )
    need_a = peak_current_bound_a(traj.velocity_rad_s, traj.acceleration_rad_s2, ident, kt)
    if need_a > lim.current_a:
        raise SafetyLimitError(
            f"even the probe move needs about {need_a:.3g} A (fitted: Mf {ident.mf_nm.value:.3g} "
            f"N·m, Ma {ident.ma_nm.value:.3g} N·m; it drew {peak_a:.3g} A), above [limits] "
            f"current_a {lim.current_a:g} A (the run's): raise it in {prof.path} if the drive and "
            "motor allow"
        )
    return res


def _resampled(traj: Trajectory, fs_hz: float, n: int, lag: int = 0) -> tuple[FloatArray, ...]:
    """Position [rad], velocity [rad/s] and acceleration [rad/s²] of ``traj`` at ``n`` samples
    of ``fs_hz`` [Hz], ``lag`` samples late."""
    t = (np.arange(n) - lag) / fs_hz
    return tuple(
        np.interp(t, traj.t_s, x)
        for x in (traj.position_rad, traj.velocity_rad_s, traj.acceleration_rad_s2)
    )


def _probe_loop(
    trace: Trace, traj: Trajectory, ident: Identification, kt: float
) -> LoopResponse | None:
    """The loop response (torque -> following error, :mod:`~canfftune.identify.loop`) of the
    probe's recording, the trajectory aligned to the drive's demand (0-3 samples late); None
    if the recording has no demand or no stable model explains it."""
    demand, actual = trace.get("position_demand_rad"), trace.get("position_rad")
    if demand is None or actual is None:
        return None
    n, fs = demand.size, trace.fs_hz
    lag = min(
        range(4),
        key=lambda k: float(np.max(np.abs(demand - demand[0] - _resampled(traj, fs, n, k)[0]))),
    )
    _, vel, acc = _resampled(traj, fs, n, lag)
    current = trace.get("current_a")
    params = tuple(e.value for e in ident.estimates)
    torque = needed_torque(params, acc, vel, actual, None if current is None else kt * current)  # type: ignore[arg-type]
    try:
        return fit_loop_response(
            torque, demand - actual, fs, rows=undisturbed(trace.get("valid"), fs)
        )
    except IdentificationError:
        return None


def predicted_error_rad(loop: LoopResponse, traj: Trajectory, ident: Identification) -> float:
    """The peak following error [rad] ``loop`` answers the torque of ``traj`` with (the
    mechanics ``ident``, from rest), without margin."""
    n = int(math.floor(traj.duration_s * loop.fs_hz)) + 1
    _, vel, acc = _resampled(traj, loop.fs_hz, n)
    j, b, mf, ma = (e.value for e in ident.estimates)
    return float(np.max(np.abs(loop.apply(j * acc + b * vel + mf * np.sign(vel) + ma))))


@dataclass(frozen=True)
class Prediction:
    """The peak current [A] and following error [rad] a move should reach (bounds with the
    margin), and the limits they are held to (None: no following-error limit)."""

    current_a: float
    error_rad: float
    current_limit_a: float
    error_limit_rad: float | None

    @property
    def fits(self) -> bool:
        """Both within their limits."""
        fe_ok = self.error_limit_rad is None or self.error_rad <= self.error_limit_rad
        return self.current_a <= self.current_limit_a and fe_ok

    def text(self) -> str:
        """The numbers, as the lines of the run say them."""
        fe = f"{self.error_rad:.3g} rad"
        if self.error_limit_rad is not None:
            fe += f" (limit {self.error_limit_rad:g} rad)"
        return f"{self.current_a:.3g} A (limit {self.current_limit_a:g} A), following error {fe}"


#: the following error's margin on the CSP path: the host's timing (late and bunched
#: setpoints) adds to the loop's error there, the probe's short recording predicts it less well
CSP_ERROR_MARGIN = 0.5


def error_margin(profile: Profile) -> float:
    """The share added to a predicted following error: :data:`MARGIN`, on the CSP path
    :data:`CSP_ERROR_MARGIN`."""
    return CSP_ERROR_MARGIN if profile.drive.motion == "csp" else MARGIN


def held_error_rad(
    profile: Profile, ident: Identification, current_a: float, speed: float
) -> float:
    """The following error [rad] a held target leaves at ``speed`` [rad/s] on the CSP path (0
    on the table path, whose drive plays its own table): a host that misses its setpoints for
    a while (a stall) makes the drive hold the target, and the axis, braking with what the
    current limit ``current_a`` [A] leaves over the friction and constant torque of ``ident``,
    overshoots it by its stopping distance ``speed² / (2 a)``."""
    if profile.drive.motion != "csp" or speed <= 0.0:
        return 0.0
    j, _, mf, ma = (abs(e.value) for e in ident.estimates)
    brake = (abs(profile.scaling.kt_nm_per_a) * current_a - ma - mf) / j if j > 0 else 0.0
    return speed * speed / (2.0 * brake) if brake > 0 else math.inf


#: a loop model's following error may reach at most this many times the probe's peak scaled by
#: the torque the loop builds up: a probe of about a second does not show the model's slow end,
#: which a test program of several seconds reaches (measured on the paper axis at 500 Hz: a
#: clean probe's model 0.41-0.42 times the scaled peak, probes the host spoilt 0.8-1.3 times; a CI
#: run, its probe not kept, refused the program for a predicted 53 rad: 11-13 times the
#: 4.0-4.7 rad the other probes scale to)
MAX_MODEL_OVER_SCALED = 4.0


def predictor(probe: ProbeResult, profile: Profile) -> Callable[[Trajectory], Prediction]:
    """The prediction of a move from the probe: the current bound of
    :func:`~canfftune.identify.predict.peak_current_bound_a`; the following error the probe's
    loop response answers the move's torque with (:func:`predicted_error_rad`), or, without
    one or where that passes :data:`MAX_MODEL_OVER_SCALED`, the probe's peak times the ratio of
    the torques the loop builds up; on the CSP path at least what a held target leaves
    (:func:`held_error_rad`); plus the margin."""
    kt, lim, ident = profile.scaling.kt_nm_per_a, profile.limits, probe.ident
    base = dynamic_torque_peak_nm(probe.traj.velocity_rad_s, probe.traj.acceleration_rad_s2, ident)

    def predict(traj: Trajectory) -> Prediction:
        w, a = traj.velocity_rad_s, traj.acceleration_rad_s2
        ratio = dynamic_torque_peak_nm(w, a, ident) / base if base > 0 else 1.0
        error = probe.peak_error_rad * max(ratio, 1.0)
        if probe.loop is not None:
            model = predicted_error_rad(probe.loop, traj, ident)
            error = model if model <= MAX_MODEL_OVER_SCALED * error else error
        speed = float(np.max(np.abs(w), initial=0.0))
        error = max(error, held_error_rad(profile, ident, lim.current_a, speed))
        return Prediction(
            peak_current_bound_a(w, a, ident, kt),
            error * (1.0 + error_margin(profile)),
            lim.current_a,
            lim.following_error_rad,
        )

    return predict


def _with_shares(profile: Profile, which: str, acc: float, vel: float) -> Profile:
    """The profile with the test program's segments (``which`` "test program") or its
    validation move scaled by the shares of acceleration and speed."""
    pr = profile.program

    def sc(m: MoveSpec) -> MoveSpec:
        return scaled_move(m, acc, vel)

    if which == "test program":
        pr = dataclasses.replace(pr, segments=tuple(sc(m) for m in pr.segments))
    else:
        pr = dataclasses.replace(pr, validation=sc(pr.validation))
    return dataclasses.replace(profile, program=pr)


#: no move (a scaled program that cannot be planned)
EMPTY = Trajectory(1.0, np.zeros(1), np.zeros(1), np.zeros(1))


def _cruises(program: Trajectory) -> bool:
    """Every move of ``program`` keeps a constant-speed phase of :data:`MIN_CRUISE_S` (viscous
    friction is identified there)."""
    return all(p.t_vel_s >= MIN_CRUISE_S for p in program.plans)


def _largest_share(ok: Callable[[float], bool]) -> float:
    """The largest share in [MIN_SHARE, 1] for which ``ok`` holds (bisection; ``ok`` holds
    at MIN_SHARE)."""
    lo, hi = MIN_SHARE, 1.0
    for _ in range(SHARE_STEPS):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo


def fit_programs(
    profile: Profile,
    probe: ProbeResult,
    settle_s: float,
    repeat: int,
    ui: Reporter,
) -> tuple[Trajectory, Trajectory]:
    """The test program and the validation move of ``profile`` (as :func:`plan_programs`
    plans them with ``settle_s`` [s] and ``repeat``), each scaled to fit what ``probe``
    predicts (:func:`predictor`); SafetyLimitError, with the numbers, for a move that does
    not fit even at :data:`MIN_SHARE` of its acceleration and speed."""
    predict = predictor(probe, profile)
    for which in ("test program", "validation move"):
        profile = _fit_one(profile, which, predict, settle_s, repeat, ui)
    return plan_programs(profile, settle_s, repeat)


def _fit_one(
    profile: Profile,
    which: str,
    predict: Callable[[Trajectory], Prediction],
    settle_s: float,
    repeat: int,
    ui: Reporter,
) -> Profile:
    """``profile`` with the move ``which`` scaled to fit: acceleration first, then speed."""
    lim = profile.limits

    def pred(acc: float, vel: float) -> Prediction:
        try:
            ident, val = plan_programs(_with_shares(profile, which, acc, vel), settle_s, repeat)
        except SafetyLimitError:  # slowed down, it no longer fits the recorder or a limit
            ident = val = EMPTY
        move = ident if which == "test program" else val
        if move is EMPTY or (move is ident and not _cruises(ident)):  # the fit needs a cruise
            return Prediction(float("inf"), float("inf"), lim.current_a, lim.following_error_rad)
        return predict(move)

    full = pred(1.0, 1.0)
    fe = error_margin(profile)
    margins = f"+{MARGIN:.0%}" + (f", following error +{fe:.0%}" if fe != MARGIN else "")
    ui.step(f"{which} predicted from the probe ({margins}): {full.text()}")
    if full.fits:
        return profile
    vel = 1.0
    if not pred(MIN_SHARE, 1.0).fits:
        slow = pred(MIN_SHARE, MIN_SHARE)
        if not slow.fits:
            raise SafetyLimitError(
                f"the {which} does not fit the axis: predicted from the probe move "
                f"{full.text()}; even at {MIN_SHARE:.0%} of its acceleration and speed "
                f"{slow.text()}; lower [program] or check [limits] in {profile.path}"
            )
        vel = _largest_share(lambda s: pred(MIN_SHARE, s).fits)
    acc = _largest_share(lambda s: pred(s, vel).fits)
    ui.step(
        f"{which} scaled to {acc:.0%} of its acceleration and jerk and {vel:.0%} of its speed "
        f"to fit: {pred(acc, vel).text()}"
    )
    return _with_shares(profile, which, acc, vel)
