"""The peer planner of ``bench_peer.py``: direct multiple shooting (or collocation) with CasADi and IPOPT.

The inputs are piecewise constant over N intervals of length h. Multiple shooting
(``method="shooting"``) integrates each interval with a fixed number of RK4 steps
(``_peer_model.rk4_interval``); collocation (``method="collocation"``) puts a Radau polynomial
on each. Decision variables: the states ``X_0 … X_N`` (and the collocation states) and the inputs
``U_0 … U_{N−1}``, optionally scaled (``X_SCALE``, û), with

* ``X_0`` the task's start state, ``X_{k+1} = F(X_k, U_k)`` (continuity);
* ``0 ≤ U_k ≤ ρ û`` (ρ = ``u_frac``, the input-space planner's margin);
* rest to rest: ``X_N = (q_end, 0)``; a sine: ``|α_k − α_ref(t_k)| ≤ track_tol`` at every node;
* the cost ``Σ |ΔU_k / û|²`` (a sine adds ``w_track Σ ((α_k − α_ref(t_k)) / 0.1°)²``).

Needs CasADi (``pip install dejax[bench]``).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import _peer_model
import casadi as ca
import numpy as np

X_SCALE = np.array([1e-3, 1e-5, 0.1, 1e-2, 1e-3, 1.0])
"""Scale of the state [m, m, rad, m/s, m/s, rad/s] inside the NLP (``PeerConfig.scaled``)."""


class PeerConfig(NamedTuple):
    """Settings of the peer planner.

    Attributes:
        interval_s: shooting interval h [s] (a multiple of the check's step).
        rk4_steps: RK4 steps per interval.
        hessian: IPOPT's ``hessian_approximation``: ``exact`` or ``limited-memory`` (L-BFGS).
        expand: expand the NLP's MX graph to SX (``expand=True``).
        scaled: decision variables scaled by ``X_SCALE`` and û; otherwise in SI units.
        guess: ``linear`` (qx and α along a quintic smoothstep between the ends, qy where the
            backbone has no axial strain, the velocities of that path, the inputs blended between the
            ends' static inputs), ``naive`` (the same with qy interpolated too), ``rollout`` (the
            start's static input held, its simulation as the states) or ``pull`` (the physical
            first guess of dejax's input-space planner, ``_pull_inputs``, and its simulation).
        u_frac: ρ, the largest input as a fraction of û.
        track_tol_deg: a sine's node bound ``|α − α_ref|`` [deg].
        w_track: weight of a sine's tracking cost.
        tol: IPOPT's ``tol``.
        max_iter: IPOPT's ``max_iter``.
        linear_solver: IPOPT's ``linear_solver``.
        threads: evaluate the N intervals on this many threads (``Function.map``); 1 = serial.
        print_level: IPOPT's ``print_level`` (0: silent).
        method: ``collocation`` (Radau collocation of ``degree`` on each interval; ``rk4_steps`` unused)
            or ``shooting`` (``rk4_steps`` RK4 steps per interval).
        degree: the collocation polynomials' degree.
    """

    interval_s: float = 0.02
    rk4_steps: int = 20
    hessian: str = "exact"
    expand: bool = False
    scaled: bool = False
    guess: str = "linear"
    u_frac: float = 0.98
    track_tol_deg: float = 0.2
    w_track: float = 1e-2
    tol: float = 1e-8
    max_iter: int = 200
    linear_solver: str = "mumps"
    threads: int = 1
    print_level: int = 0
    method: str = "shooting"
    degree: int = 3


class PeerTask(NamedTuple):
    """A task for the peer (SI units, radians).

    Attributes:
        sine: False: rest to rest from ``x_start`` to ``(q_end, 0)``; True: follow
            ``α(t) = center + amp sin(2π freq t)`` from ``x_start``.
        x_start: the start state ``[q, q̇]``, f64[6].
        q_end, u_start, u_end: the end pose f64[3] and the ends' static inputs f64[2] [N].
        duration: T [s].
        amp, freq, center: the sine [rad, Hz, rad].
    """

    sine: bool
    x_start: np.ndarray
    q_end: np.ndarray
    u_start: np.ndarray
    u_end: np.ndarray
    duration: float
    amp: float = 0.0
    freq: float = 0.0
    center: float = 0.0

    def alpha_ref(self, t):
        """The sine's α(t) [rad] at times t [s]."""
        return self.center + self.amp * np.sin(2.0 * np.pi * self.freq * np.asarray(t))


class PeerResult(NamedTuple):
    """A solved (or failed) peer NLP.

    Attributes:
        u: the inputs, f64[N, 2] [N], ``u[k]`` held over ``[k h, (k+1) h)``.
        x: the node states, f64[N+1, 6].
        h: the interval [s].
        status: IPOPT's return status.
        converged: IPOPT reported success.
        iterations: IPOPT iterations.
        build_s: wall time to build the NLP and its solver (CasADi's code generation in memory) [s].
        solve_s: wall time of the IPOPT solve [s].
    """

    u: np.ndarray
    x: np.ndarray
    h: float
    status: str
    converged: bool
    iterations: int
    build_s: float
    solve_s: float


def intervals(task: PeerTask, cfg: PeerConfig) -> int:
    """The number N of shooting intervals: ``T / h``, rounded."""
    return max(1, int(round(task.duration / cfg.interval_s)))


def _smoothstep5(s):
    return 10 * s**3 - 15 * s**4 + 6 * s**5, (30 * s**2 - 60 * s**3 + 30 * s**4)


def _inextensible_qy(p, qx, al, qxd, ald):
    """``qy`` [m] and ``q̇y`` [m/s] where the backbone has no axial strain (``ua = Δᵀ G1 Δ``,
    ``docs/model.md``) at ``(qx, α)`` and their rates (arrays of one shape)."""
    ut, utd = -qx / p.Lb, -qxd / p.Lb
    g = (-3.0 / 5.0) * ut**2 + 2.0 / 20.0 * ut * al + (-1.0 / 15.0) * al**2
    gd = (-6.0 / 5.0) * ut * utd + 2.0 / 20.0 * (utd * al + ut * ald) + (-2.0 / 15.0) * al * ald
    return p.Lb * (1.0 + g), p.Lb * gd


PULL_PEAK = 0.78
"""The ``pull`` guess's peak input of the pulling DEA, as a fraction of û."""


def _pull_inputs(p, task: PeerTask, t: np.ndarray) -> np.ndarray:
    """The ``pull`` guess's inputs f64[len(t), 2] [N] at times t [s]: the ends' static inputs blended
    by a quintic smoothstep, and the DEA that pulls towards the goal (DEA 2 for α rising, DEA 1 for α
    falling) raised towards ``PULL_PEAK`` û along a Gaussian at 0.4 T of width 0.15 T. A sine: the
    DEA that pulls α out of the well it is climbing out of (α above the centre and falling: DEA 1;
    below and rising: DEA 2), with the weight ``(−d ḋ)⁺ / max``, ``d = α_ref − centre``."""
    T = task.duration
    s, _ = _smoothstep5(t / T)
    u = task.u_start + np.outer(s, task.u_end - task.u_start)
    if task.sine:
        d = task.alpha_ref(t) - task.center
        dd = 2 * np.pi * task.freq * task.amp * np.cos(2 * np.pi * task.freq * t)
        climb = np.maximum(-d * dd, 0.0)
        climb = climb / max(climb.max(), 1e-30)
        w = np.stack([climb * (d > 0), climb * (d < 0)], axis=1)
    else:
        bump = np.exp(-(((t / T - 0.4) / 0.15) ** 2))
        up = task.q_end[2] > task.x_start[2]
        w = np.stack([bump * (not up), bump * up], axis=1)
    return u + w * (PULL_PEAK * p.u_max - u)


def initial_guess(p, task: PeerTask, cfg: PeerConfig, n: int, step) -> tuple[np.ndarray, np.ndarray]:
    """The first guess ``(X f64[N+1, 6], U f64[N, 2])`` of ``cfg.guess`` (see ``PeerConfig``)."""
    T = task.duration
    t = np.linspace(0.0, T, n + 1)
    h = T / n
    if cfg.guess in ("rollout", "pull"):
        x = [np.asarray(task.x_start, float)]
        u = np.tile(task.u_start, (n, 1))
        if cfg.guess == "pull":
            u = _pull_inputs(p, task, t[:-1] + 0.5 * h)
        for k in range(n):
            x.append(np.asarray(step(x[-1], u[k], h)).ravel())
        return np.array(x), u
    if task.sine:
        # α on the sine, qx along the start's tangent (the band's), qy as below.
        q0 = task.x_start[:3]
        a = task.alpha_ref(t)
        ad = 2 * np.pi * task.freq * task.amp * np.cos(2 * np.pi * task.freq * t)
        slope = task.x_start[3:] / task.x_start[5] if abs(task.x_start[5]) > 1e-12 else np.array([0.0, 0.0, 1.0])
        q = q0 + np.outer(a - q0[2], slope)
        qd = np.outer(ad, slope)
        if cfg.guess == "linear":
            q[:, 1], qd[:, 1] = _inextensible_qy(p, q[:, 0], q[:, 2], qd[:, 0], qd[:, 2])
        return np.hstack([q, qd]), np.tile(task.u_start, (n, 1))
    s, ds = _smoothstep5(t / T)
    q = task.x_start[:3] + np.outer(s, task.q_end - task.x_start[:3])
    qd = np.outer(ds / T, task.q_end - task.x_start[:3])
    if cfg.guess == "linear":  # qy on the inextensible backbone's surface: ua = Δᵀ G1 Δ
        q[:, 1], qd[:, 1] = _inextensible_qy(p, q[:, 0], q[:, 2], qd[:, 0], qd[:, 2])
    sm, _ = _smoothstep5((t[:-1] + 0.5 * h) / T)
    u = task.u_start + np.outer(sm, task.u_end - task.u_start)
    return np.hstack([q, qd]), u


def _collocation_residuals(model, cfg: PeerConfig, X, Xc, U, h: float, xs):
    """Radau collocation of degree d on each interval: the state polynomial through ``X_k`` and the
    d collocation states ``Xc[:, k d + j]`` satisfies ``ẋ = f(x, U_k)`` at the d Radau points, and
    its end (the last Radau point) is ``X_{k+1}``. Residuals scaled by ``xs``, stacked in a column."""
    d, n = cfg.degree, U.shape[1]
    tau = np.concatenate([[0.0], ca.collocation_points(d, "radau")])
    C = np.zeros((d + 1, d + 1))  # C[r, j]: derivative at tau_j of the Lagrange basis polynomial r
    for r in range(d + 1):
        coeff = np.array([1.0])
        for s in range(d + 1):
            if s != r:
                coeff = np.convolve(coeff, [1.0, -tau[s]]) / (tau[r] - tau[s])
        dpoly = np.polyder(coeff)
        C[r] = np.polyval(dpoly, tau)
    rhs = model.rhs.map(n * d, "thread", cfg.threads) if cfg.threads > 1 else model.rhs.map(n * d)
    F = rhs(Xc, _repeat_cols(U, d))
    res = []
    for j in range(1, d + 1):
        # Σ_r C[r, j] x_r at the collocation point j of every interval, as a 6 × n matrix
        poly = C[0, j] * X[:, :n]
        for r in range(1, d + 1):
            poly = poly + C[r, j] * Xc[:, r - 1::d]
        res.append((poly - h * F[:, j - 1::d]) / ca.DM(xs))
    res.append((Xc[:, d - 1::d] - X[:, 1:]) / ca.DM(xs))
    return ca.vertcat(*[ca.vec(r) for r in res])


def _repeat_cols(U, d: int):
    """``U`` (2 × n) with each column repeated d times in place (2 × n d)."""
    return ca.horzcat(*[U[:, k] for k in range(U.shape[1]) for _ in range(d)])


def solve(p, task: PeerTask, cfg: PeerConfig = PeerConfig(), model=None) -> PeerResult:
    """Plan ``task`` for the robot ``p`` with IPOPT.

    Args:
        p: a ``dejax.Params``.
        task: a ``PeerTask``.
        cfg: the settings.
        model: a ``_peer_model.PeerModel`` of ``p`` (built if None; its building is not timed).

    Returns:
        A ``PeerResult`` (``converged`` False when IPOPT did not report success).
    """
    model = model or _peer_model.build(p)
    t0 = time.perf_counter()
    n = intervals(task, cfg)
    h = task.duration / n
    step = _peer_model.rk4_interval(model, cfg.rk4_steps)
    xs = X_SCALE if cfg.scaled else np.ones(6)
    us = p.u_max if cfg.scaled else 1.0
    umax = cfg.u_frac * p.u_max

    nc = n * cfg.degree if cfg.method == "collocation" else 0
    W = ca.MX.sym("w", 6 * (n + 1) + 6 * nc + 2 * n)
    Xs = ca.reshape(W[: 6 * (n + 1)], 6, n + 1)
    Us = ca.reshape(W[6 * (n + 1 + nc):], 2, n)
    X = Xs * ca.DM(xs)
    U = Us * us
    if cfg.method == "collocation":
        Xc = ca.reshape(W[6 * (n + 1): 6 * (n + 1 + nc)], 6, nc) * ca.DM(xs)
        g = _collocation_residuals(model, cfg, X, Xc, U, h, xs)
    else:
        mapped = step.map(n, "thread", cfg.threads) if cfg.threads > 1 else step.map(n)
        Xn = mapped(X[:, :n], U, h)
        g = ca.vec((Xn - X[:, 1:]) / ca.DM(xs))
    dU = ca.horzcat(ca.DM(task.u_start) - U[:, :1], ca.diff(U, 1, 1)) / p.u_max
    J = ca.sumsqr(dU)
    t_nodes = np.linspace(0.0, task.duration, n + 1)

    lbx = np.full((6, n + 1), -np.inf)
    ubx = np.full((6, n + 1), np.inf)
    lbx[:, 0] = ubx[:, 0] = task.x_start
    if task.sine:
        ref = task.alpha_ref(t_nodes)
        tol = np.radians(cfg.track_tol_deg)
        lbx[2, 1:], ubx[2, 1:] = ref[1:] - tol, ref[1:] + tol
        J = J + cfg.w_track * ca.sumsqr((X[2, :] - ca.DM(ref).T) / np.radians(0.1))
    else:
        lbx[:, n] = ubx[:, n] = np.concatenate([task.q_end, np.zeros(3)])
    lbx, ubx = lbx / xs[:, None], ubx / xs[:, None]
    lbw = np.concatenate([lbx.T.ravel(), np.full(6 * nc, -np.inf), np.zeros(2 * n)])
    ubw = np.concatenate([ubx.T.ravel(), np.full(6 * nc, np.inf), np.full(2 * n, umax / us)])

    x0, u0 = initial_guess(p, task, cfg, n, step)
    # the collocation states on the chords between the guess's nodes
    tau = np.asarray(ca.collocation_points(cfg.degree, "radau")) if nc else np.zeros(0)
    xc0 = (x0[:-1, None, :] + tau[None, :, None] * (x0[1:] - x0[:-1])[:, None, :]).reshape(-1, 6)
    w0 = np.concatenate([(x0 / xs).ravel(), (xc0 / xs).ravel(), (np.clip(u0, 0.0, umax) / us).ravel()])
    w0 = np.clip(w0, lbw, ubw)

    opts = {"expand": cfg.expand, "print_time": False,
            "ipopt": {"hessian_approximation": cfg.hessian, "linear_solver": cfg.linear_solver, "tol": cfg.tol,
                      "max_iter": cfg.max_iter, "print_level": cfg.print_level, "sb": "yes"}}
    solver = ca.nlpsol("peer", "ipopt", {"x": W, "f": J, "g": g}, opts)
    build_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    sol = solver(x0=w0, lbx=lbw, ubx=ubw, lbg=0.0, ubg=0.0)
    solve_s = time.perf_counter() - t1
    stats = solver.stats()
    w = np.asarray(sol["x"]).ravel()
    x = (w[: 6 * (n + 1)].reshape(n + 1, 6)) * xs
    u = np.clip(w[6 * (n + 1 + nc):].reshape(n, 2) * us, 0.0, umax)
    return PeerResult(u, x, h, str(stats["return_status"]), bool(stats["success"]), int(stats["iter_count"]),
                      build_s, solve_s)
