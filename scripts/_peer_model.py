"""The robot model of ``docs/model.md`` in CasADi symbolics, for the peer benchmark (``bench_peer.py``).

Written from the equations of ``docs/model.md``, not from ``dejax.model``:
``M q̈ + D(q) q̇ + G(q) = J(q)ᵀ u`` with ``q = [qx, qy, α]`` [m, m, rad], ``u`` the two
DEA inputs [N], ``G = ∇V`` by CasADi's own differentiation of the potential, and ``J = ∂l_DE/∂q``
likewise. ``tests/test_peer_model.py`` checks it against ``dejax.model``.

Only the numbers are taken from a ``dejax.Params`` (its fields and the derived ``EI``, ``beam_d``,
``A0``); CasADi must be installed (``pip install dejax[bench]``).
"""

from __future__ import annotations

from typing import NamedTuple

import casadi as ca

SIDES = (-1.0, 1.0)
"""Side signs ``s_i`` of DEA 1 (left) and DEA 2 (right)."""


class PeerModel(NamedTuple):
    """The model as CasADi functions (SX inside; every argument and result a dense column).

    Attributes:
        mass: ``M`` [kg, kg, kg m²], 3 × 3, constant (a function of nothing).
        lengths: ``q ↦ l_DE(q)`` [m], 3 → 2.
        jacobian: ``q ↦ J(q)``, 3 → 2 × 3.
        potential: ``q ↦ V(q)`` [J], 3 → 1.
        force: ``q ↦ G(q) = ∇V`` [N, N, N m], 3 → 3.
        damping: ``q ↦ D(q)``, 3 → 3 × 3.
        accel: ``(q, q̇, u) ↦ q̈ = M⁻¹(Jᵀu − D q̇ − G)``, (3, 3, 2) → 3.
        rhs: ``(x, u) ↦ ẋ`` for ``x = [q, q̇]``, (6, 2) → 6.
        static_input: ``q ↦ (J Jᵀ)⁻¹ J G`` [N], 3 → 2 (the input holding q at rest on the equilibrium set).
    """

    mass: ca.Function
    lengths: ca.Function
    jacobian: ca.Function
    potential: ca.Function
    force: ca.Function
    damping: ca.Function
    accel: ca.Function
    rhs: ca.Function
    static_input: ca.Function


def build(p) -> PeerModel:
    """The CasADi model of the robot ``p``.

    Args:
        p: a ``dejax.Params`` (only its numbers are read).

    Returns:
        A ``PeerModel``.
    """
    q = ca.SX.sym("q", 3)
    qd = ca.SX.sym("qd", 3)
    u = ca.SX.sym("u", 2)
    qx, qy, al = q[0], q[1], q[2]

    # Geometry: B_i = (s_i b, 0), P_i = (qx, qy) + R(α)(s_i a, 0).
    lengths = []
    for s in SIDES:
        px = qx + s * p.a * ca.cos(al)
        py = qy + s * p.a * ca.sin(al)
        lengths.append(ca.sqrt((px - s * p.b) ** 2 + py**2))
    l_de = ca.vertcat(*lengths)
    J = ca.jacobian(l_de, q)

    # Backbone: Awtar & Sen's beam constraint model, clamped at the base.
    ut = -qx / p.Lb
    ua = (qy - p.Lb) / p.Lb
    dv = ca.vertcat(ut, al)
    K0 = ca.DM([[12.0, -6.0], [-6.0, 4.0]])
    G1 = ca.DM([[-3.0 / 5.0, 1.0 / 20.0], [1.0 / 20.0, -1.0 / 15.0]])
    G2 = ca.DM([[1.0 / 700.0, -1.0 / 1400.0], [-1.0 / 1400.0, 11.0 / 6300.0]])
    d = 12.0 * p.Lb**2 / p.t_beam**2
    EI = p.E_beam * p.w_beam * p.t_beam**3 / 12.0
    quad = lambda m: ca.mtimes([dv.T, m, dv])
    v_beam = EI / p.Lb * (0.5 * quad(K0) + 0.5 * d * (ua - quad(G1)) ** 2 / (1.0 + d * quad(G2)))

    # DEAs: Yeoh energy of a uniaxial, incompressible stretch λ = l / L1.
    A0 = p.n_layers * p.W0 * p.z0
    v_dea = 0
    for li in lengths:
        lam = li / p.L1
        i1m3 = lam**2 + 2.0 / lam - 3.0
        v_dea += A0 * p.L1 * (p.C10 * i1m3 + p.C20 * i1m3**2 + p.C30 * i1m3**3)

    V = v_beam + v_dea + p.m * p.g * qy
    G = ca.gradient(V, q)
    M = ca.diag(ca.DM([p.m, p.m, p.Jp]))
    D = p.c_DE * ca.mtimes(J.T, J) + ca.diag(ca.DM([p.d_x, p.d_y, p.d_alpha]))
    qdd = ca.solve(M, ca.mtimes(J.T, u) - ca.mtimes(D, qd) - G)
    x = ca.vertcat(q, qd)
    JJt = ca.mtimes(J, J.T)
    u_static = ca.solve(JJt, ca.mtimes(J, G))
    return PeerModel(
        mass=ca.Function("mass", [], [M]),
        lengths=ca.Function("lengths", [q], [l_de]),
        jacobian=ca.Function("jacobian", [q], [J]),
        potential=ca.Function("potential", [q], [V]),
        force=ca.Function("force", [q], [G]),
        damping=ca.Function("damping", [q], [D]),
        accel=ca.Function("accel", [q, qd, u], [qdd]),
        rhs=ca.Function("rhs", [x, u], [ca.vertcat(qd, qdd)]),
        static_input=ca.Function("static_input", [q], [u_static]),
    )


def rk4_interval(model: PeerModel, steps: int) -> ca.Function:
    """One shooting interval: ``steps`` classical RK4 steps of ``ẋ = f(x, u)`` with u held.

    Args:
        model: the ``PeerModel``.
        steps: RK4 steps per interval.

    Returns:
        ``(x [6], u [2], h [1]) ↦ x(h)``: the state after an interval of length h [s].
    """
    x = ca.SX.sym("x", 6)
    u = ca.SX.sym("u", 2)
    h = ca.SX.sym("h")
    dt = h / steps
    xk = x
    for _ in range(steps):
        k1 = model.rhs(xk, u)
        k2 = model.rhs(xk + 0.5 * dt * k1, u)
        k3 = model.rhs(xk + 0.5 * dt * k2, u)
        k4 = model.rhs(xk + dt * k3, u)
        xk = xk + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return ca.Function("interval", [x, u, h], [xk])
