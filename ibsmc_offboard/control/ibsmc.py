"""The paper's integral backstepping sliding mode control laws (docs/math.md §4-5; eqs 31-53).

Pure functions with explicit integrator state. Gains are diagonal (``LoopGains`` holds
the diagonals as 3-tuples). The hot path is written on plain floats: the same
translational law on numpy 3-vectors measured about 12 us per call against about 5 us
here (bench/bench_core.py times this one).

Translational law (eqs 43-53), any frame whose axes match the gains (the project runs it
in NED, the replication in the paper's z-up frame):

    ep     = P_d - P,   chi = integral of ep dt
    e3     = ep + J2 chi                                            (eq 45)
    alpha3 = P_d_dot + A2 e3 + J2 ep                                (eq 47)
    S2     = alpha3 - P_dot                                         (eqs 49-50)
    alpha4 = P_d_ddot + A2 (S2 - A2 e3) + J2 (P_d_dot - P_dot)
             + Q2 S2 + eps2 sat(S2)        [+ e3 with the textbook cross term]   (eq 52)

Rotational law (eqs 31-42):

    ea     = eta_d - eta (wrapped to (-pi, pi]),  xi = integral of ea dt
    e1     = ea + J1 xi                                             (eq 31)
    alpha1 = eta_d_dot + A1 e1 + J1 ea                              (eq 33)
    S1     = alpha1 - eta_dot                                       (eqs 37-38)
    alpha2 = I [ eta_d_ddot + A1 (S1 - A1 e1) + J1 (eta_d_dot - eta_dot)
                 + f(w) + eps1 sat(S1) + Q1 S1   [+ e1 textbook] ]  (eq 40)
    M      = alpha2 + Mg                                            (eq 36)

with ``f(w) = I^-1 (w x I w)``. The integral uses the rectangle rule: the error term
``J chi`` uses the integral up to the previous sample, and the returned ``chi_next``
adds ``ep dt`` (unless integration is frozen, the anti-windup hook).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..frames import wrap_pi
from ..paramtypes import LoopGains

FloatArray = NDArray[np.float64]
Vec = Sequence[float] | FloatArray
Mask = bool | Sequence[bool]

__all__ = [
    "RotationalOutput",
    "RotationalState",
    "TranslationalOutput",
    "TranslationalState",
    "conditional_integration_mask",
    "next_state_conditional",
    "rotational_law",
    "sat",
    "translational_law",
]


def _f3(x: Vec) -> tuple[float, float, float]:
    if isinstance(x, np.ndarray):
        a, b, c = x.tolist()
        return (a, b, c)
    return (float(x[0]), float(x[1]), float(x[2]))


def _mask3(m: Mask) -> tuple[bool, bool, bool]:
    if isinstance(m, (bool, np.bool_)):
        b = bool(m)
        return (b, b, b)
    return (bool(m[0]), bool(m[1]), bool(m[2]))


def _sat1(s: float, delta: float) -> float:
    if s > delta:
        return 1.0
    if s < -delta:
        return -1.0
    return s / delta


def _sat3(s0: float, s1: float, s2: float, delta: float, mode: str
          ) -> tuple[float, float, float]:
    if mode == "axis":
        return (_sat1(s0, delta), _sat1(s1, delta), _sat1(s2, delta))
    n = max(math.sqrt(s0 * s0 + s1 * s1 + s2 * s2), delta)
    return (s0 / n, s1 / n, s2 / n)


def sat(s: Vec, delta: float, mode: str = "axis") -> FloatArray:
    """Boundary-layer saturation of eq 41 (docs/math.md §5).

    ``mode="axis"`` (default): per component ``s/delta`` inside ``|s| <= delta``, else
    ``sign(s)``. ``mode="norm"``: the vector form ``s / max(|s|, delta)``.
    """
    if not delta > 0:
        raise ValueError("delta must be > 0")
    if mode not in ("axis", "norm"):
        raise ValueError("mode must be 'axis' or 'norm'")
    return np.array(_sat3(*_f3(s), delta, mode))


@dataclass(frozen=True)
class TranslationalState:
    """Integrator state of the position loop: chi = integral of ep dt (m s)."""

    chi: FloatArray

    @staticmethod
    def zero() -> TranslationalState:
        return TranslationalState(np.zeros(3))


@dataclass(frozen=True)
class TranslationalOutput:
    alpha4: FloatArray    # desired acceleration, frame of the inputs, gravity excluded (m/s^2)
    ep: FloatArray        # position error P_d - P (m)
    e3: FloatArray        # ep + J2 chi (eq 45)
    S2: FloatArray        # sliding surface (m/s), eq 50
    chi_next: FloatArray  # integral after this sample (m s)
    alpha3: FloatArray    # virtual velocity command (m/s), eq 47

    def next_state(self) -> TranslationalState:
        return TranslationalState(self.chi_next)


def translational_law(gains: LoopGains, state: TranslationalState, p_d: Vec, v_d: Vec,
                      a_d: Vec, p: Vec, v: Vec, dt: float, integrate: Mask = True
                      ) -> TranslationalOutput:
    """IB-SMC position law, eqs 43-53 (docs/math.md §4).

    ``p_d, v_d, a_d`` the reference (m, m/s, m/s^2), ``p, v`` the vehicle, all in one
    frame; ``dt`` (s) the control period, used only to advance the integral.
    ``integrate`` False (or per axis) freezes chi: the anti-windup hook.
    """
    A0, A1, A2 = gains.A
    J0, J1, J2 = gains.J
    Q0, Q1, Q2 = gains.Q
    k0, k1, k2 = gains.eps
    pd0, pd1, pd2 = _f3(p_d)
    vd0, vd1, vd2 = _f3(v_d)
    ad0, ad1, ad2 = _f3(a_d)
    p0, p1, p2 = _f3(p)
    v0, v1, v2 = _f3(v)
    c0, c1, c2 = _f3(state.chi)
    ep0, ep1, ep2 = pd0 - p0, pd1 - p1, pd2 - p2
    e0, e1, e2 = ep0 + J0 * c0, ep1 + J1 * c1, ep2 + J2 * c2
    al0 = vd0 + A0 * e0 + J0 * ep0
    al1 = vd1 + A1 * e1 + J1 * ep1
    al2 = vd2 + A2 * e2 + J2 * ep2
    s0, s1, s2 = al0 - v0, al1 - v1, al2 - v2
    z0, z1, z2 = _sat3(s0, s1, s2, gains.delta, gains.sat_mode)
    a0 = ad0 + A0 * (s0 - A0 * e0) + J0 * (vd0 - v0) + Q0 * s0 + k0 * z0
    a1 = ad1 + A1 * (s1 - A1 * e1) + J1 * (vd1 - v1) + Q1 * s1 + k1 * z1
    a2 = ad2 + A2 * (s2 - A2 * e2) + J2 * (vd2 - v2) + Q2 * s2 + k2 * z2
    if gains.textbook_cross_term:
        a0, a1, a2 = a0 + e0, a1 + e1, a2 + e2
    i0, i1, i2 = _mask3(integrate)
    n0 = c0 + ep0 * dt if i0 else c0
    n1 = c1 + ep1 * dt if i1 else c1
    n2 = c2 + ep2 * dt if i2 else c2
    return TranslationalOutput(
        alpha4=np.array((a0, a1, a2)), ep=np.array((ep0, ep1, ep2)),
        e3=np.array((e0, e1, e2)), S2=np.array((s0, s1, s2)),
        chi_next=np.array((n0, n1, n2)), alpha3=np.array((al0, al1, al2)))


def conditional_integration_mask(saturated: bool, alpha4: Vec, a_achieved: Vec, ep: Vec,
                                 tol: float = 1e-9) -> tuple[bool, bool, bool]:
    """Per-axis 'keep integrating' for conditional integration (anti-windup).

    chi raises alpha4 (d alpha4 / d chi = (Q + eps/Delta) A J > 0 per axis), so while
    the allocation is saturated an axis stops integrating when the achieved acceleration
    falls short of alpha4 on that axis and ep would push alpha4 further the same way.
    Unsaturated: integrate every axis.
    """
    if not saturated:
        return (True, True, True)
    a = _f3(alpha4)
    b = _f3(a_achieved)
    e = _f3(ep)
    return tuple(not ((ai - bi) * ei > 0.0 and abs(ai - bi) > tol)  # type: ignore[return-value]
                 for ai, bi, ei in zip(a, b, e, strict=True))


def next_state_conditional(state: TranslationalState, out: TranslationalOutput,
                           saturated: bool, a_achieved: Vec, dt: float
                           ) -> TranslationalState:
    """The integrator state after ``out`` with conditional integration (flight loop helper).

    Use it instead of ``out.next_state()`` once the allocation has said whether it hit a
    limit: axes pushing further into saturation keep their previous chi.
    """
    mask = conditional_integration_mask(saturated, out.alpha4, a_achieved, out.ep)
    c = _f3(state.chi)
    e = _f3(out.ep)
    return TranslationalState(np.array([ci + ei * dt if m else ci
                                        for ci, ei, m in zip(c, e, mask, strict=True)]))


@dataclass(frozen=True)
class RotationalState:
    """Integrator state of the attitude loop: xi = integral of ea dt (rad s)."""

    xi: FloatArray

    @staticmethod
    def zero() -> RotationalState:
        return RotationalState(np.zeros(3))


@dataclass(frozen=True)
class RotationalOutput:
    torque: FloatArray    # M = alpha2 + Mg (eq 36), body frame, N m
    alpha2: FloatArray    # eq 40, N m
    ea: FloatArray        # attitude error eta_d - eta (rad), wrapped
    e1: FloatArray        # ea + J1 xi (eq 31)
    S1: FloatArray        # sliding surface (rad/s), eq 38
    alpha1: FloatArray    # virtual Euler-rate command (rad/s), eq 33
    xi_next: FloatArray   # integral after this sample (rad s)

    def next_state(self) -> RotationalState:
        return RotationalState(self.xi_next)


def rotational_law(gains: LoopGains, state: RotationalState, eta_d: Vec, eta_d_dot: Vec,
                   eta_d_ddot: Vec, eta: Vec, eta_dot: Vec, omega_body: Vec,
                   inertia_kg_m2: Vec, dt: float, integrate: Mask = True,
                   gyro_torque: Vec | None = None) -> RotationalOutput:
    """IB-SMC attitude law, eqs 31-42 (docs/math.md §5); returns the body torque M (N m).

    ``eta_d, eta`` (roll, pitch, yaw) rad; ``eta_d_dot, eta_d_ddot`` the reference's
    derivatives (see ``differentiator``); ``eta_dot`` the vehicle's Euler rates (the
    paper takes it equal to ``omega_body`` near hover; pass whichever the caller uses);
    ``omega_body`` (rad/s) enters ``f(w)``; ``gyro_torque`` is Mg (eq 36), zero if None.
    """
    A0, A1, A2 = gains.A
    J0, J1, J2 = gains.J
    Q0, Q1, Q2 = gains.Q
    k0, k1, k2 = gains.eps
    ix, iy, iz = (float(v) for v in inertia_kg_m2)
    d0, d1, d2 = _f3(eta_d)
    dd0, dd1, dd2 = _f3(eta_d_dot)
    ddd0, ddd1, ddd2 = _f3(eta_d_ddot)
    h0, h1, h2 = _f3(eta)
    hd0, hd1, hd2 = _f3(eta_dot)
    wx, wy, wz = _f3(omega_body)
    x0, x1, x2 = _f3(state.xi)
    ea0, ea1, ea2 = wrap_pi(d0 - h0), wrap_pi(d1 - h1), wrap_pi(d2 - h2)
    e0, e1, e2 = ea0 + J0 * x0, ea1 + J1 * x1, ea2 + J2 * x2
    al0 = dd0 + A0 * e0 + J0 * ea0
    al1 = dd1 + A1 * e1 + J1 * ea1
    al2 = dd2 + A2 * e2 + J2 * ea2
    s0, s1, s2 = al0 - hd0, al1 - hd1, al2 - hd2
    z0, z1, z2 = _sat3(s0, s1, s2, gains.delta, gains.sat_mode)
    # f(w) = I^-1 (w x I w); multiplied by I below, so only w x I w is needed.
    cx = (iz - iy) * wy * wz
    cy = (ix - iz) * wz * wx
    cz = (iy - ix) * wx * wy
    u0 = ddd0 + A0 * (s0 - A0 * e0) + J0 * (dd0 - hd0) + k0 * z0 + Q0 * s0
    u1 = ddd1 + A1 * (s1 - A1 * e1) + J1 * (dd1 - hd1) + k1 * z1 + Q1 * s1
    u2 = ddd2 + A2 * (s2 - A2 * e2) + J2 * (dd2 - hd2) + k2 * z2 + Q2 * s2
    if gains.textbook_cross_term:
        u0, u1, u2 = u0 + e0, u1 + e1, u2 + e2
    m0, m1, m2 = ix * u0 + cx, iy * u1 + cy, iz * u2 + cz
    g0, g1, g2 = (0.0, 0.0, 0.0) if gyro_torque is None else _f3(gyro_torque)
    i0, i1, i2 = _mask3(integrate)
    n0 = x0 + ea0 * dt if i0 else x0
    n1 = x1 + ea1 * dt if i1 else x1
    n2 = x2 + ea2 * dt if i2 else x2
    return RotationalOutput(
        torque=np.array((m0 + g0, m1 + g1, m2 + g2)), alpha2=np.array((m0, m1, m2)),
        ea=np.array((ea0, ea1, ea2)), e1=np.array((e0, e1, e2)), S1=np.array((s0, s1, s2)),
        alpha1=np.array((al0, al1, al2)), xi_next=np.array((n0, n1, n2)))
