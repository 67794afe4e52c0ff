"""Contact detection from proprioception: a generalized-momentum observer (De Luca / Haddadin).

The arm's dynamics M(q) qdd + C(q, qd) qd + G(q) = tau + tau_ext give, for the momentum p = M(q) qd,
dp/dt = tau + C^T qd - G + tau_ext. The residual

    r = K_O (p - p0 - integral(tau + C^T qd - G + r) dt)

follows tau_ext through a first-order lag of bandwidth K_O (dr/dt = K_O (tau_ext - r)) and needs neither
the joint acceleration nor the inverse of M. Here tau is what the muscles give at the *measured* pressures
and q (``MuscleModel.torque``, the model the actuator inverse uses) minus the passive joint damping at the
measured P_t (``robot.damping_max_nms`` scaled by P_t / P_t,max, as the plant has it); M, C^T qd and G come
from ``ArmModel``. The discrete form integrates one sampling interval exactly for a constant tau_ext:
r_k = a r_(k-1) + (1 - a) ((p_k - p_(k-1)) / dt - mean(beta_(k-1), beta_k)), a = exp(-K_O dt),
beta = tau + C^T qd - G (trapezoid: the pressures ramp inside a period), beta passed through the velocity
estimate's first-order filter (``control.velocity_filter_hz``) since p is made of the filtered velocity.

Detection: any joint's |r_j| above its threshold, with the same sign, in ``safety.contact_confirm_samples``
consecutive encoder samples raises it (a sample taken at a displaced instant — bus or board jitter — makes
a one-sample spike followed by one of the other sign); an impact is confirmed at its second such sample
when |r_j| is still rising and the samples already add up to ``contact_confirm_samples`` thresholds. It
clears when every |r_j| has fallen below ``contact_release_ratio`` times its threshold (hysteresis).
The threshold is dynamic: ``safety.contact_threshold_nm[j]`` plus ``safety.contact_inertia_uncertainty``
times |M(q) qdd + C qd|_j as the observer estimates it (``MomentumObserver.inertial``, the same filters as r):
a relative error eps of the model's link masses and inertias leaves eps times the inertial torque in r.
Isolation: a force on link k gives r = J_k^T F, which is zero on the joints outboard of k, so the contacted
link is the most distal joint whose residual exceeds its threshold. A joint within
``contact_limit_margin_rad`` of its hard stop is not used (the stop's reaction is an external torque too).
The configured (static) thresholds cover the model error that remains at rest and in steady motion on the
perturbed plants (gravity, muscle force, the filters' lag); docs/safety.md has the measurements.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controller.control.actuator import MuscleModel
from controller.control.arm_model import ArmModel

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ContactEvent:
    """A detection: when, which link (0-based), the residual then (Nm) and the joint that tripped."""

    t: float
    link: int
    residual_nm: tuple[float, ...]
    joint: int

    @property
    def reason(self) -> str:
        r = ", ".join(f"{x:+.2f}" for x in self.residual_nm)
        return f"contact on link {self.link + 1} (external torque [{r}] Nm, joint {self.joint + 1} over threshold)"


class MomentumObserver:
    """The residual r (Nm per joint) from q, qd and the measured muscle pressures, one update per sample."""

    def __init__(self, arm: ArmModel, muscles: MuscleModel, damping_max_nms: FloatArray | tuple[float, ...],
                 pt_max_bar: float, gain_per_s: float, gap_s: float = math.inf, settle_s: float = 0.0,
                 velocity_filter_hz: float | None = None) -> None:
        if not gain_per_s > 0.0:
            raise ValueError(f"observer gain must be > 0, got {gain_per_s}")
        if not (gap_s > 0.0 and settle_s >= 0.0):
            raise ValueError(f"observer gap must be > 0 and settle time >= 0, got {gap_s}, {settle_s}")
        self.arm, self.muscles, self.gain = arm, muscles, float(gain_per_s)
        self.gap_s, self.settle_s = float(gap_s), float(settle_s)
        if velocity_filter_hz is not None and not velocity_filter_hz > 0.0:
            raise ValueError(f"velocity filter must be > 0 Hz, got {velocity_filter_hz}")
        # beta through the same first-order filter as the velocity estimate that the momentum is made of
        self._w = None if velocity_filter_hz is None else 2.0 * math.pi * float(velocity_filter_hz)
        self._bf: list[float] | None = None  # filtered beta
        self._braw: list[float] = []
        self._settle_until = -math.inf  # bridging: samples before this only add to the integral of beta
        self._beta_int = np.zeros(2 * arm.n)  # integral of (beta, C^T qd) from the anchor sample to the last one
        self._bridge: list[float] | None = None
        self._t_last = math.nan  # the last sample seen (the anchor is self._t)
        self._restart_until = -math.inf
        self._damp_per_bar = np.asarray(damping_max_nms, dtype=float) / pt_max_bar
        self.r = np.zeros(arm.n)
        self.r_time = math.nan  # the sample time r was computed at (held through a bridge: not a new value)
        self.tau_model = np.zeros(arm.n)
        # the inertial torque M(q) qdd + C(q, qd) qd the model reads from the measured motion, through the same
        # filters as r (the dynamic threshold's input: a relative inertia error eps leaves eps times it in r)
        self.inertial = np.zeros(arm.n)
        self._p: list[float] | None = None
        self._beta = [0.0] * (2 * arm.n)  # beta then C^T qd, as filtered
        self._t = math.nan
        # the per-cycle path works on Python floats (3 joints: ~8x cheaper than the numpy forms, which
        # stay as the reference: ArmModel.mass_matrix / coriolis_transpose_qd / gravity_torque, tests)
        b = arm._b_matrix()
        self._b = [[float(x) for x in row] for row in b]
        self._inertia = [float(x) for x in arm.link_inertia]
        m, L = arm.masses, arm.lengths
        outboard = np.concatenate([np.cumsum(m[::-1])[::-1][1:], [0.0]])
        self._gc = [float(x) for x in -arm.gravity * (L * outboard + 0.5 * m * L)]
        self._dpb = [float(x) for x in self._damp_per_bar]
        mu = muscles
        self._mus = ([float(x) for x in mu.radius], mu.area * 1e5, mu.a, mu.b, mu.k, mu.eps0, mu.l0, 1.0 / mu.k)

    def reset(self) -> None:
        """Forget the history (after a gap or a NaN): the next sample restarts at r = 0."""
        self._p = None
        self.r[:] = 0.0
        self.inertial[:] = 0.0
        self._t = self.r_time = math.nan
        self._bridge = None
        self._bf = None

    @property
    def initialised(self) -> bool:
        return self._p is not None

    def joint_torque(self, q: FloatArray, qd: FloatArray, p_ag: FloatArray, p_ant: FloatArray) -> FloatArray:
        """tau the muscles and the passive damping exert at the measured pressures (Nm)."""
        tau = self.muscles.torque(q, p_ag, p_ant)
        return np.asarray(tau - self._damp_per_bar * (np.asarray(p_ag) + np.asarray(p_ant)) * qd)

    def momentum_terms(self, q: list[float], qd: list[float], p_ag: list[float],
                       p_ant: list[float]) -> tuple[list[float], list[float], list[float], list[float]]:
        """(p = M qd, beta = tau + C^T qd - G, tau, C^T qd) on Python floats: the numpy forms' arithmetic."""
        n = len(q)
        th, w = [0.0] * n, [0.0] * n
        a_th = a_w = 0.0
        for j in range(n):
            a_th += q[j]
            a_w += qd[j]
            th[j], w[j] = a_th, a_w
        b, inertia = self._b, self._inertia
        p_th, d_th = [0.0] * n, [0.0] * n
        for i in range(n):
            bi = b[i]
            acc = inertia[i] * w[i]
            dacc = 0.0
            for k in range(n):
                x = th[i] - th[k]
                acc += bi[k] * math.cos(x) * w[k]
                dacc -= bi[k] * math.sin(x) * w[i] * w[k]
            p_th[i], d_th[i] = acc, dacc
        radius, ab, a, bb, kk, eps0, l0, e_hi = self._mus
        p, beta, tau, ctqd = [0.0] * n, [0.0] * n, [0.0] * n, [0.0] * n
        sp = sd = sg = 0.0
        for j in range(n - 1, -1, -1):
            sp += p_th[j]
            sd += d_th[j]
            sg += self._gc[j] * math.sin(th[j])
            r = radius[j]
            d = r * q[j] / l0
            e = eps0 + d
            e = 0.0 if e < 0.0 else (e_hi if e > e_hi else e)
            u = 1.0 - kk * e
            c_ag = ab * (a * u * u - bb)
            c_ag = 0.0 if c_ag < 0.0 else c_ag
            e = eps0 - d
            e = 0.0 if e < 0.0 else (e_hi if e > e_hi else e)
            u = 1.0 - kk * e
            c_ant = ab * (a * u * u - bb)
            c_ant = 0.0 if c_ant < 0.0 else c_ant
            tj = r * (p_ag[j] * c_ag - p_ant[j] * c_ant) - self._dpb[j] * (p_ag[j] + p_ant[j]) * qd[j]
            p[j], tau[j], ctqd[j] = sp, tj, sd
            beta[j] = tj + sd - sg
        return p, beta, tau, ctqd

    def update(self, t: float, q: FloatArray, qd: FloatArray, p_ag: FloatArray, p_ant: FloatArray,
               max_gap_s: float = 0.05) -> FloatArray:
        """One sample at time ``t`` — the *sampling* time of q (the encoder's, not the loop's wake-up: a late
        cycle must not stretch dt under an unchanged momentum step); returns r (kept in ``self.r``). The same
        ``t`` again (a cycle without a new encoder sample: late feedback) keeps r as it is — a zero momentum
        change over a nonzero dt would read the whole dynamic torque as external. Non-finite input or a gap
        of more than ``max_gap_s`` resets.

        Bridging: after a gap of more than ``gap_s`` between samples (a stalled board or bus: the samples
        that follow it were taken late, at unknown instants, and the velocity filter is resettling) and after
        a restart, the momentum is not differenced for ``settle_s``: r is held, beta is integrated over the
        samples, and the first sample after that closes one long step from the last trusted sample (exact for
        a constant external torque, so a contact that starts meanwhile is still seen, only later). A sample
        time error of 1 ms in a 2 ms step is 50 % of the momentum change; in a 14 ms bridge, 7 %. After a
        restart r stays 0 for ``settle_s``, re-anchored at every sample (the first velocities after a long
        gap are an average over it, or 0)."""
        if self._p is not None and t == self._t_last:
            return self.r
        qs, qds, pa, pb = q.tolist(), qd.tolist(), p_ag.tolist(), p_ant.tolist()
        if not all(math.isfinite(x) for x in (*qs, *qds, *pa, *pb)):
            self.reset()
            return self.r
        p, beta, tau, ctqd = self.momentum_terms(qs, qds, pa, pb)
        out_r, out_tau, out_h = self.r, self.tau_model, self.inertial
        n = len(p)
        for j, x in enumerate(tau):
            out_tau[j] = x
        dt = t - self._t_last
        # beta and C^T qd side by side (2n values): filtered, integrated and bridged alike
        bc = beta + ctqd
        if self._w is not None:
            bc = self._filter_beta(bc, dt if self._p is not None else math.nan, max_gap_s)
        restart = self._p is None or not (0.0 < dt <= max_gap_s) or (self._bridge is not None and
                                                                       t - self._t > max_gap_s)
        if restart or t < self._restart_until:
            # (re)start: r = 0, anchored at the newest sample until the velocity estimate has settled
            if restart:
                self._restart_until = t + self.settle_s
            self._p, self._beta, self._t, self._t_last = p, bc, t, t
            self._bridge = None
            out_r[:] = 0.0
            out_h[:] = 0.0
            self.r_time = t
            return out_r
        p0 = self._p
        assert p0 is not None  # (re)started above otherwise
        if self._bridge is None and dt > self.gap_s:
            self._start_bridge(t, self._beta)  # from the last trusted sample (the anchor)
        if self._bridge is not None:
            bi, bl = self._beta_int, self._bridge
            for j in range(len(bc)):
                bi[j] += 0.5 * (bc[j] + bl[j]) * dt
            self._bridge, self._t_last = bc, t
            if t < self._settle_until:
                return out_r
            span = t - self._t
            a = math.exp(-self.gain * span)
            for j in range(n):
                dp = (p[j] - p0[j]) / span
                out_r[j] = a * float(out_r[j]) + (1.0 - a) * (dp - float(bi[j]) / span)
                out_h[j] = a * float(out_h[j]) + (1.0 - a) * (dp - float(bi[n + j]) / span)
            self._bridge = None
            self._p, self._beta, self._t = p, bc, t
            self.r_time = t
            return out_r
        a = math.exp(-self.gain * dt)
        b0 = self._beta
        for j in range(n):
            dp = (p[j] - p0[j]) / dt
            out_r[j] = a * float(out_r[j]) + (1.0 - a) * (dp - 0.5 * (bc[j] + b0[j]))
            out_h[j] = a * float(out_h[j]) + (1.0 - a) * (dp - 0.5 * (bc[n + j] + b0[n + j]))
        self._p, self._beta, self._t, self._t_last = p, bc, t, t
        self.r_time = t
        return out_r

    def _filter_beta(self, beta: list[float], dt: float, max_gap_s: float) -> list[float]:
        """beta low-passed like the velocity: the momentum is M(q) times the *filtered* velocity, so its change
        lags the true dynamics by the filter; an unfiltered beta then reads that lag (large where the joint
        acceleration changes fast, e.g. a light link braked hard) as an external torque. The raw velocity is
        the mean over the sample interval, so the filter takes the interval's mean beta. A contact torque
        passes the momentum's filter either way: this adds no detection lag."""
        bf = self._bf
        if bf is None or not (0.0 < dt <= max_gap_s):
            self._bf, self._braw = list(beta), list(beta)
            return list(beta)
        assert self._w is not None
        al = 1.0 - math.exp(-self._w * dt)
        braw = self._braw
        for j, b in enumerate(beta):
            bf[j] += al * (0.5 * (b + braw[j]) - bf[j])
        self._braw = list(beta)
        return list(bf)

    def _start_bridge(self, t: float, beta_anchor: list[float]) -> None:
        if self.settle_s <= 0.0:
            return
        self._settle_until = t + self.settle_s
        self._beta_int[:] = 0.0
        self._bridge = list(beta_anchor)


class ContactDetector:
    """Per-joint thresholds with hysteresis and contacted-link isolation on top of a residual.

    ``inertia_uncertainty`` eps: the relative error the arm model's link masses and inertias may have. Such an
    error leaves eps times the inertial torque M(q) qdd + C qd in the residual (the observer reads the motion
    with the wrong inertia), so while the arm accelerates each joint's threshold grows by eps times that
    torque as the observer estimates it (``MomentumObserver.inertial``, through the residual's own filters):
    a dynamic threshold (Haddadin). At rest or in steady motion it is the configured one."""

    def __init__(self, threshold_nm: FloatArray | tuple[float, ...], release_ratio: float,
                 limits: FloatArray | tuple[float, ...], limit_margin_rad: float, confirm_samples: int = 1,
                 inertia_uncertainty: float = 0.0) -> None:
        if not (0.0 < release_ratio <= 1.0):
            raise ValueError(f"release ratio must be in (0, 1], got {release_ratio}")
        if confirm_samples < 1:
            raise ValueError(f"confirm samples must be >= 1, got {confirm_samples}")
        if not 0.0 <= inertia_uncertainty < 1.0:
            raise ValueError(f"inertia uncertainty must be in [0, 1), got {inertia_uncertainty}")
        self.confirm = int(confirm_samples)
        self.eps = float(inertia_uncertainty)
        self.base = [float(x) for x in threshold_nm]
        if not all(x > 0.0 for x in self.base):
            raise ValueError(f"contact thresholds must be > 0, got {self.base}")
        self.ratio = float(release_ratio)
        self.on = list(self.base)  # this sample's thresholds (the base plus the inertial term)
        self.off = [x * release_ratio for x in self.on]
        self._near = [float(x) - limit_margin_rad for x in limits]
        self.active = False
        self.event: ContactEvent | None = None
        self._count = [0] * len(self.on)  # consecutive samples over the threshold, per joint
        self._sign = [0.0] * len(self.on)
        self._sum = [0.0] * len(self.on)  # ... and the sum of |r_j| / threshold_j over them
        self._last = [0.0] * len(self.on)  # |r_j| / threshold_j at the last of them
        self._hist: list[list[float]] = []  # |inertial_j| over the last confirm_samples samples
        self._sample = math.nan

    def reset(self) -> None:
        self.active, self.event = False, None
        self._count = [0] * len(self.on)
        self._sum = [0.0] * len(self.on)
        self._hist = []
        self._sample = math.nan
        self.on = list(self.base)
        self.off = [x * self.ratio for x in self.on]

    def _dynamic(self, inertial: FloatArray, new: bool) -> None:
        """This sample's thresholds from the smallest |inertial_j| over the last ``confirm_samples`` samples:
        an impact's deceleration raises the inertial estimate as fast as the residual (the contact torque
        is in both), while the motion's own inertial torque, smooth at the filters' bandwidth, changes little
        over a few ms; so an impact is judged against the threshold the free motion had just before it."""
        if new or not self._hist:
            self._hist.append([abs(x) for x in inertial.tolist()])
            if len(self._hist) > self.confirm:
                del self._hist[0]
        least = [min(col) for col in zip(*self._hist, strict=True)]
        self.on = [b + self.eps * h for b, h in zip(self.base, least, strict=True)]
        self.off = [x * self.ratio for x in self.on]

    def usable(self, q: FloatArray) -> list[bool]:
        """Per joint: not within the limit margin of its hard stop."""
        return [abs(qj) < lim for qj, lim in zip(q.tolist(), self._near, strict=True)]

    def _magnitudes(self, r: FloatArray, q: FloatArray) -> list[float]:
        """|r_j|, 0 for a joint at its hard stop."""
        return [abs(x) if abs(qj) < lim else 0.0 for x, qj, lim in zip(r.tolist(), q.tolist(), self._near,
                                                                        strict=True)]

    def update(self, t: float, r: FloatArray, q: FloatArray, sample_t: float = math.nan,
               inertial: FloatArray | None = None) -> ContactEvent | None:
        """The new event when a contact starts this sample, else None (``active`` says whether one lasts).
        ``sample_t``: the residual's sample time; a call with the same one again (no new encoder sample) does
        not count towards ``confirm_samples`` (NaN: every call is a new sample). ``inertial``: the observer's
        inertial torque estimate for the dynamic threshold (None: the configured thresholds)."""
        mag = self._magnitudes(r, q)
        new = sample_t != self._sample  # NaN: always new
        self._sample = sample_t
        if inertial is not None and self.eps > 0.0:
            self._dynamic(inertial, new)
        if self.active:
            if all(m < off for m, off in zip(mag, self.off, strict=True)):
                self.active = False
            return None
        rel = [m / on for m, on in zip(mag, self.on, strict=True)]
        count, sign, acc, last, rs = self._count, self._sign, self._sum, self._last, r.tolist()
        tripped = False
        for j, x in enumerate(rel):
            if x <= 1.0:
                count[j] = 0
            elif new:
                s = 1.0 if rs[j] > 0.0 else -1.0
                if count[j] and s == sign[j]:
                    count[j] += 1
                    acc[j] += x
                    # an impact: still rising at the second sample and already confirm_samples thresholds'
                    # worth (a displaced sample's spike falls, or turns sign, at the next one)
                    if count[j] >= 2 and x > last[j] and acc[j] >= self.confirm:
                        tripped = True
                else:
                    count[j], acc[j] = 1, x
                sign[j], last[j] = s, x
            tripped = tripped or count[j] >= self.confirm
        if not tripped:
            return None
        self.active = True
        self._count = [0] * len(self.on)
        self._sum = [0.0] * len(self.on)
        # the most distal joint carrying a clear share of its threshold: outboard joints see no torque
        link = max(j for j, x in enumerate(rel) if x > 0.5)
        joint = max(range(len(rel)), key=rel.__getitem__)
        self.event = ContactEvent(t, link, tuple(float(x) for x in r), joint)
        return self.event

    def clear_below(self, r: FloatArray, q: FloatArray) -> bool:
        """True when every usable joint's residual is under its release level."""
        return all(m < off for m, off in zip(self._magnitudes(r, q), self.off, strict=True))
