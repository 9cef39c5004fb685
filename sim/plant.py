"""The simulated axis: current loop, mechanics with friction and stiction, encoder, current sensor.

Model (SI units, angle ``theta`` in rad, speed ``w`` in rad/s, current ``i`` in A)::

    tau * di/dt = u - (i + n)                       current loop on the *measured* current
    J * dw/dt   = Kt*i - B*w - F(w) - Ma            mechanics, paper eq. 5
    dtheta/dt   = w

``u`` is the current command of the cycle, clipped to ``current_limit_a`` and held over the cycle
(zero-order hold). ``n`` is the current sensor's noise: one seeded Gaussian sample of std
``current_noise_a`` per cycle, the same sample that the drive reads as ``i_meas = i + n`` at the
start of that cycle. The loop regulates the measured value, so it drives the true current toward
``u - n``: the noise enters the true current low-pass filtered, and the measured current is
``true + n``. (Holding ``n`` over the cycle is the sensor sampled once per cycle; it is exactly
what a loop that sees ``i + n`` does.)

Friction ``F`` has the sign of the motion: ``d * (mf_d + ds * exp(-(w/ws)^2))`` with ``d = +-1``
the direction, ``mf_d`` the Coulomb friction of that direction (``mf_nm`` / ``mf_neg_nm``), ``ds``
the static excess (``ms_nm - mf_nm``) and ``ws`` the Stribeck speed (no exponential when unset,
i.e. static ``mf_d + ds`` at rest, kinetic ``mf_d`` in motion). Stiction is real: at rest the axis
stays at rest while the applied torque ``Kt*i - Ma`` lies within ``[-(mf_neg+ds), mf_pos+ds]``.

Integration is exact for the piecewise-linear model: with the direction (hence the friction)
fixed, the current loop and the mechanics are linear with constant inputs over a cycle, and
their flow is evaluated in closed form (divided differences of ``exp``, robust for ``B = 0`` and
for ``B/J = 1/tau``; the full-cycle coefficients are computed once). A cycle is split at the
instant ``w`` reaches zero (found by safeguarded Newton on the closed form; a dip through zero
and back within one cycle is detected too, since ``dw/dt`` has at most one zero per piece) and
at the breakaway instant (closed form: ``i(t)`` is monotone within a piece). At a zero crossing
the axis either sticks or continues in the direction of the applied torque, so there is no
chatter at reversals. Only the Stribeck exponential is nonlinear: near standstill
(``|w| < 7 ws``) it is integrated with ``stribeck_substeps`` substeps per cycle, each with the
friction frozen at a midpoint prediction (second order).

``brake = True`` stops the axis at once and holds it (``w = 0``, ``theta`` frozen); the current
loop still runs.

Everything per cycle is pure-Python scalar arithmetic; noise comes from a seeded
:class:`numpy.random.Generator` in pre-generated blocks.
"""

from __future__ import annotations

import math

import numpy as np

from .config import SimConfig

#: Stribeck exponential below this many ``ws`` is integrated with substeps (exp(-49) ~ 5e-22)
_STRIBECK_RANGE = 7.0
_NOISE_BLOCK = 4096
_MAX_EVENTS = 200


def _dd1(x: float, y: float) -> float:
    """First divided difference of exp at x, y: ``(e^x - e^y)/(x - y)``, ``e^x`` if x == y."""
    if x > y:
        x, y = y, x
    h = x - y  # <= 0: expm1 cannot overflow
    return math.exp(y) * (math.expm1(h) / h if h != 0.0 else 1.0)


def _dd2(x: float, y: float, z: float) -> float:
    """Second divided difference of exp at x, y, z (robust for coinciding points)."""
    x0, x1, x2 = sorted((x, y, z))
    spread = x2 - x0
    if spread > 0.5:
        return (_dd1(x1, x2) - _dd1(x0, x1)) / spread
    # Taylor around the mean: sum_k h_k(y) / (k+2)!, h_k complete homogeneous polynomials
    m = (x0 + x1 + x2) / 3.0
    y0, y1, y2 = x0 - m, x1 - m, x2 - m
    p = [0.0, 0.0, y0 * y0 + y1 * y1 + y2 * y2]
    h = [1.0]
    total = 0.5
    fact = 2.0
    q0, q1, q2 = y0 * y0, y1 * y1, y2 * y2
    for k in range(1, 17):  # |y| <= 1/3: the k = 16 term is below 1e-20
        if k >= 3:
            q0 *= y0
            q1 *= y1
            q2 *= y2
            p.append(q0 + q1 + q2)
        hk = sum(p[j] * h[k - j] for j in range(1, k + 1)) / k
        h.append(hk)
        fact *= k + 2
        total += hk / fact
    return math.exp(m) * total


def flow_coefficients(
    a: float, b: float, t: float
) -> tuple[float, float, float, float, float, float]:
    """Closed-form flow of the linear piece over ``t`` seconds.

    With ``a = B/J``, ``b = 1/tau``, constant command ``u`` and constant torque ``c``
    (``F = (Kt*u - c)/J``, ``d0 = i0 - u``, ``k = Kt/J``)::

        i(t)     = u + d0*eb
        w(t)     = w0*ea + F*E1 + k*d0*G
        theta(t) = theta0 + w0*E1 + F*E2 + k*d0*H

    Returns ``(ea, eb, E1, E2, G, H)``.
    """
    xa = -a * t
    xb = -b * t
    return (
        math.exp(xa),
        math.exp(xb),
        t * _dd1(0.0, xa),
        t * t * _dd2(0.0, 0.0, xa),
        t * _dd1(xa, xb),
        t * t * _dd2(0.0, xa, xb),
    )


class Plant:
    """The axis of one drive, advanced one control cycle at a time with :meth:`step`.

    Parameters
    ----------
    config : SimConfig
        The simulated hardware (``[sim]`` table).
    seed : int, optional
        Seed of the current-noise generator; default ``config.seed``.
    stribeck_substeps : int
        Substeps per cycle near standstill when a Stribeck curve is configured.

    Attributes
    ----------
    i_a : float
        True motor current [A].
    w_rad_s : float
        Speed [rad/s].
    theta_rad : float
        Angle [rad], 0 at construction.
    direction : int
        +1 / -1 while moving, 0 while stuck (at rest, held by static friction or the brake).
    brake : bool
        True holds the axis still (applying it stops the axis at once); the current loop
        keeps running.
    """

    def __init__(
        self, config: SimConfig, seed: int | None = None, *, stribeck_substeps: int = 16
    ) -> None:
        self.config = config
        self.i_a = 0.0
        self.w_rad_s = 0.0
        self.theta_rad = 0.0
        self.direction = 0
        self._brake = False
        self._t = config.cycle_s
        self._tau = config.current_loop_tau_s
        self._a = config.b_nms_per_rad / config.j_kgm2
        self._b = 1.0 / config.current_loop_tau_s
        self._kt = config.kt_nm_per_a
        self._j = config.j_kgm2
        self._kt_j = config.kt_nm_per_a / config.j_kgm2
        self._ma = config.ma_nm
        self._mf_pos = config.mf_nm
        self._mf_neg = config.mf_negative_nm
        self._ds = config.static_excess_nm
        self._static_pos = self._mf_pos + self._ds
        self._static_neg = self._mf_neg + self._ds
        ws = config.stribeck_speed_rad_s
        self._stribeck = ws is not None and self._ds > 0.0
        self._ws = ws if ws is not None else 1.0
        self._w_fast = _STRIBECK_RANGE * self._ws if self._stribeck else 0.0
        # constant torque (Ma + kinetic friction far from standstill) per direction, over J
        self._cj_pos = (self._ma + self._mf_pos) / self._j
        self._cj_neg = (self._ma - self._mf_neg) / self._j
        self._i_lim = config.current_limit_a
        self._cpr = config.counts_per_rad
        self._quantise = config.quantise_encoder
        # |w(s) - w0| <= s*(|f| + k|d0| + a|w0|)/(1 - a s) within a piece of length s (a s < 1)
        a_t = self._a * self._t
        self._dip_gain = self._t / (1.0 - a_t) if a_t < 0.5 else math.inf
        self._lam = abs(self._b - self._a)  # |b - a|: G = e^{-min(a,b) t}(1 - e^{-lam t})/lam
        self._slow_a = self._a <= self._b
        self._full = flow_coefficients(self._a, self._b, self._t)
        self._n_sub = max(1, int(stribeck_substeps))
        h = self._t / self._n_sub
        self._sub = (
            flow_coefficients(self._a, self._b, h),
            flow_coefficients(self._a, self._b, h / 2),
        )
        # noise: the sample of the cycle about to be stepped is self._n
        self._noise_std = config.current_noise_a
        self._rng = np.random.default_rng(config.seed if seed is None else seed)
        self._noise: list[float] = []
        self._noise_pos = 0
        self._n = 0.0
        self._next_noise()

    def add_load(self, torque_nm: float) -> None:
        """A constant load torque [N·m] acts on the axis from now on (with Ma, against the
        motor's torque)."""
        self._ma += torque_nm
        self._cj_pos = (self._ma + self._mf_pos) / self._j
        self._cj_neg = (self._ma - self._mf_neg) / self._j

    # ------------------------------------------------------------------ sensors
    @property
    def noise_a(self) -> float:
        """Current-sensor noise of the coming cycle [A]."""
        return self._n

    @property
    def current_measured_a(self) -> float:
        """Current as the drive measures it at the start of the coming cycle [A]."""
        return self.i_a + self._n

    @property
    def position_counts_exact(self) -> float:
        """Angle in encoder counts, unquantised."""
        return self.theta_rad * self._cpr

    @property
    def encoder_counts(self) -> float:
        """Encoder reading [counts]: floor of the angle in counts if ``quantise_encoder``."""
        p = self.theta_rad * self._cpr
        return float(math.floor(p)) if self._quantise else p

    @property
    def brake(self) -> bool:
        """Holding brake; applying it stops the axis at once (``w = 0``, stuck)."""
        return self._brake

    @brake.setter
    def brake(self, on: bool) -> None:
        self._brake = bool(on)
        if self._brake:
            self.w_rad_s = 0.0
            self.direction = 0

    @property
    def stuck(self) -> bool:
        """True while the axis is at rest (stiction or brake)."""
        return self.direction == 0

    def _next_noise(self) -> None:
        if self._noise_std == 0.0:
            self._n = 0.0
            return
        if self._noise_pos >= len(self._noise):
            self._noise = (self._rng.standard_normal(_NOISE_BLOCK) * self._noise_std).tolist()
            self._noise_pos = 0
        self._n = self._noise[self._noise_pos]
        self._noise_pos += 1

    # ------------------------------------------------------------------ dynamics
    def step(self, u_a: float) -> None:
        """Advance one cycle (1/Fs) with the current command ``u_a`` [A] held over it."""
        lim = self._i_lim
        if u_a > lim:
            u_a = lim
        elif u_a < -lim:
            u_a = -lim
        u = u_a - self._n
        if self._noise_std != 0.0:
            pos = self._noise_pos
            if pos >= len(self._noise):
                self._next_noise()
            else:
                self._n = self._noise[pos]
                self._noise_pos = pos + 1
        ea, eb, e1, e2, g, hh = self._full
        if self._brake:
            self.i_a = u + (self.i_a - u) * eb
            return
        d = self.direction
        w0 = self.w_rad_s
        if d == 0:
            # fast path: at rest and staying at rest (the torque stays inside the band)
            i1 = u + (self.i_a - u) * eb
            ta0 = self._kt * self.i_a - self._ma
            ta1 = self._kt * i1 - self._ma
            lo, hi = -self._static_neg, self._static_pos
            if lo <= ta0 <= hi and lo <= ta1 <= hi:
                self.i_a = i1
                return
        elif d * w0 > self._w_fast:
            # fast path: a whole cycle in one direction, far from the Stribeck range
            i0 = self.i_a
            d0 = i0 - u
            kt_j = self._kt_j
            f = kt_j * u - (self._cj_pos if d > 0 else self._cj_neg)
            w1 = w0 * ea + f * e1 + kt_j * d0 * g
            if d * w1 > self._w_fast:
                a = self._a
                wd0 = f + kt_j * d0 - a * w0
                wd1 = f + kt_j * d0 * eb - a * w1
                # no minimum inside the cycle, or one that cannot reach the threshold
                if not (d * wd0 < 0.0 < d * wd1) or d * w0 - self._w_fast > self._dip_gain * (
                    abs(f) + kt_j * abs(d0) + a * abs(w0)
                ):
                    self.i_a = u + d0 * eb
                    self.w_rad_s = w1
                    self.theta_rad += w0 * e1 + f * e2 + kt_j * d0 * hh
                    return
        self._step_general(u)

    def _step_general(self, u: float) -> None:
        """One cycle with events: breakaway, zero crossings, sticking, Stribeck substeps."""
        t_left = self._t
        full = True  # t_left is still the whole cycle (precomputed coefficients apply)
        fresh = False  # the current piece starts from rest
        for _ in range(_MAX_EVENTS):
            if t_left <= 0.0:
                return
            d = self.direction
            if d == 0:
                used = self._stuck_piece(t_left, u, full)
                fresh = True
            else:
                if not fresh and d * self.w_rad_s <= 0.0:
                    # came to rest exactly at the end of the previous piece: decide now
                    self.w_rad_s = 0.0
                    self._decide()
                    fresh = True
                    continue
                if self._stribeck:
                    used, crossed = self._move_stribeck(t_left, u, d, fresh, full)
                else:
                    c = self._cj_pos if d > 0 else self._cj_neg
                    coef = self._full if full else None
                    used, crossed = self._move(t_left, u, d, c, fresh, coef)
                if crossed:
                    self._decide()
                    fresh = True
                else:
                    fresh = False
            if used > 0.0:
                full = False
            t_left -= used
        raise RuntimeError("plant: too many friction events within one cycle")

    def _decide(self) -> None:
        """At rest (w = 0): stick, or move in the direction of the applied torque."""
        ta = self._kt * self.i_a - self._ma
        if ta > self._static_pos:
            self.direction = 1
        elif ta < -self._static_neg:
            self.direction = -1
        else:
            self.direction = 0
        self.w_rad_s = 0.0

    def _stuck_piece(self, t: float, u: float, full: bool) -> float:
        """At rest for up to ``t`` s; returns the time used (less than ``t`` at breakaway)."""
        i0 = self.i_a
        ta0 = self._kt * i0 - self._ma
        if ta0 > self._static_pos:
            self.direction = 1
            return 0.0
        if ta0 < -self._static_neg:
            self.direction = -1
            return 0.0
        eb = self._full[1] if full else math.exp(-self._b * t)
        i1 = u + (i0 - u) * eb
        ta1 = self._kt * i1 - self._ma
        if -self._static_neg <= ta1 <= self._static_pos:
            self.i_a = i1
            return t
        # breakaway: i(t) is monotone toward u, so it crosses the band edge once
        if ta1 > self._static_pos:
            target = (self._ma + self._static_pos) / self._kt
            self.direction = 1
        else:
            target = (self._ma - self._static_neg) / self._kt
            self.direction = -1
        ratio = (target - u) / (i0 - u)
        tb = -self._tau * math.log(ratio) if ratio > 0.0 else t
        tb = min(max(tb, 0.0), t)
        self.i_a = target
        return tb

    # one linear piece: direction d fixed, constant torque
    def _eval_w(self, t: float, w0: float, d0: float, f: float) -> tuple[float, float, float]:
        """Speed, acceleration and jerk at ``t`` of the present piece (closed form)."""
        a, b, kt_j, lam = self._a, self._b, self._kt_j, self._lam
        ea = math.exp(-a * t)
        eb = math.exp(-b * t)
        e1 = -math.expm1(-a * t) / a if a != 0.0 else t
        g = (-math.expm1(-lam * t) / lam if lam != 0.0 else t) * (ea if self._slow_a else eb)
        w = w0 * ea + f * e1 + kt_j * d0 * g
        wd = f + kt_j * d0 * eb - a * w
        return w, wd, -kt_j * b * d0 * eb - a * wd

    def _root(
        self,
        order: int,
        lo: float,
        hi: float,
        v_lo: float,
        v_hi: float,
        sign: int,
        piece: tuple[float, float, float],
    ) -> float:
        """Zero in ``[lo, hi]`` of ``sign*w`` (order 0) or ``sign*dw/dt`` (order 1).

        ``v_lo > 0 >= v_hi`` are the values at the ends; ``piece = (w0, d0, f)``. Newton from
        the secant point, bisection whenever a step leaves the bracket or converges slowly.
        Accurate to about 1e-15 of ``hi`` for order 0; 1e-10 for order 1 (where the speed is
        extremal, so the time matters only to second order).
        """
        tol = (1e-15 if order == 0 else 1e-10) * hi
        x = lo + (hi - lo) * v_lo / (v_lo - v_hi)
        dx_old = hi - lo
        for _ in range(100):
            w, wd, wdd = self._eval_w(x, *piece)
            v, dv = (sign * w, sign * wd) if order == 0 else (sign * wd, sign * wdd)
            if v == 0.0:
                return x
            if v > 0.0:
                lo = x
            else:
                hi = x
            if hi - lo <= tol:
                return hi
            x_new = x - v / dv if dv != 0.0 else lo
            if not lo < x_new < hi or abs(2.0 * v) > abs(dx_old * dv):
                x_new = 0.5 * (lo + hi)
            dx_old = abs(x_new - x)
            x = x_new
            if dx_old <= tol:
                return x
        return hi

    def _move(
        self,
        t: float,
        u: float,
        d: int,
        cj: float,
        fresh: bool,
        coef: tuple[float, float, float, float, float, float] | None,
    ) -> tuple[float, bool]:
        """Move in direction ``d`` for up to ``t`` s with the torque ``cj*J`` held constant.

        Returns ``(time used, stopped)``; ``stopped`` means ``w`` reached zero at the end of the
        time used (the state is left there, with ``w = 0``).
        """
        if coef is None:
            coef = flow_coefficients(self._a, self._b, t)
        ea, eb, e1, e2, g, hh = coef
        a, kt_j = self._a, self._kt_j
        i0, w0 = self.i_a, self.w_rad_s
        d0 = i0 - u
        f = kt_j * u - cj
        w1 = w0 * ea + f * e1 + kt_j * d0 * g
        wd0 = f + kt_j * d0 - a * w0
        wd1 = f + kt_j * d0 * eb - a * w1
        g0, g1, gp0, gp1 = d * w0, d * w1, d * wd0, d * wd1
        piece = (w0, d0, f)
        tc = -1.0
        if fresh:
            # from rest: g rises first; it comes back to zero only after its maximum
            if g1 <= 0.0:
                if gp1 < 0.0 < gp0:
                    ts = self._root(1, 0.0, t, gp0, gp1, d, piece)
                    gs = d * self._eval_w(ts, *piece)[0]
                    tc = self._root(0, ts, t, gs, g1, d, piece) if gs > 0.0 else ts
                else:
                    w1 = 0.0  # rounding at the breakaway boundary: still at rest
        elif g1 <= 0.0:
            tc = self._root(0, 0.0, t, g0, g1, d, piece) if g0 > 0.0 else 0.0
        elif gp0 < 0.0 < gp1 and not (
            a * t < 0.5 and g0 > t / (1.0 - a * t) * (abs(f) + kt_j * abs(d0) + a * abs(w0))
        ):
            ts = self._root(1, 0.0, t, -gp0, -gp1, -d, piece)
            gs = d * self._eval_w(ts, *piece)[0]
            if gs <= 0.0:
                tc = self._root(0, 0.0, ts, g0, gs, d, piece) if g0 > 0.0 else 0.0
        if tc < 0.0:
            self.i_a = u + d0 * eb
            self.w_rad_s = w1
            self.theta_rad += w0 * e1 + f * e2 + kt_j * d0 * hh
            return t, False
        ea, eb, e1, e2, g, hh = flow_coefficients(self._a, self._b, tc)
        self.i_a = u + d0 * eb
        self.w_rad_s = 0.0
        self.theta_rad += w0 * e1 + f * e2 + kt_j * d0 * hh
        return tc, True

    def _move_stribeck(
        self, t: float, u: float, d: int, fresh: bool, full: bool
    ) -> tuple[float, bool]:
        """Moving piece with the Stribeck curve: frozen-friction substeps near standstill."""
        n = self._n_sub
        h = t / n
        if full:
            sub, half = self._sub
        else:
            sub, half = (
                flow_coefficients(self._a, self._b, h),
                flow_coefficients(self._a, self._b, h / 2),
            )
        mf = self._mf_pos if d > 0 else self._mf_neg
        ws = self._ws
        used = 0.0
        for _ in range(n):
            w0 = self.w_rad_s
            if d * w0 > self._w_fast and not fresh:
                cj = (self._ma + d * mf) / self._j
            else:
                # midpoint prediction of the friction over the substep
                fr0 = mf + self._ds * math.exp(-((w0 / ws) ** 2))
                cj0 = (self._ma + d * fr0) / self._j
                d0 = self.i_a - u
                f0 = self._kt_j * u - cj0
                wh = w0 * half[0] + f0 * half[2] + self._kt_j * d0 * half[4]
                frh = mf + self._ds * math.exp(-((wh / ws) ** 2))
                cj = (self._ma + d * frh) / self._j
            step_used, crossed = self._move(h, u, d, cj, fresh, sub)
            used += step_used
            fresh = False
            if crossed:
                return used, True
        return t, False
