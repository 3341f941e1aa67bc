"""Independent reference implementations (SymPy) of the model, for tests only.

Written from design.md §2 without using dejax's model code.
"""

import numpy as np
import sympy as sp


def sympy_potential(p):
    """V(q) rewritten from design.md §2 in SymPy, independently of dejax.model."""
    qx, qy, al = sp.symbols("qx qy al", real=True)
    EI = p.E_beam * p.w_beam * p.t_beam**3 / 12
    d = 12 * p.Lb**2 / p.t_beam**2
    ut, ua = -qx / p.Lb, (qy - p.Lb) / p.Lb
    D = sp.Matrix([ut, al])
    K0 = sp.Matrix([[12, -6], [-6, 4]])
    G1 = sp.Matrix([[-sp.Rational(3, 5), sp.Rational(1, 20)], [sp.Rational(1, 20), -sp.Rational(1, 15)]])
    G2 = sp.Matrix([[sp.Rational(1, 700), -sp.Rational(1, 1400)], [-sp.Rational(1, 1400), sp.Rational(11, 6300)]])
    Vb = EI / p.Lb * (sp.Rational(1, 2) * (D.T * K0 * D)[0]
                      + d / 2 * (ua - (D.T * G1 * D)[0]) ** 2 / (1 + d * (D.T * G2 * D)[0]))
    A0 = p.n_layers * p.W0 * p.z0
    Vdea = 0
    lengths = []
    for s in (-1, 1):
        px = qx + s * p.a * sp.cos(al)
        py = qy + s * p.a * sp.sin(al)
        l = sp.sqrt((px - s * p.b) ** 2 + py**2)
        lengths.append(l)
        lam = l / p.L1
        i1 = lam**2 + 2 / lam - 3
        Vdea += A0 * p.L1 * (p.C10 * i1 + p.C20 * i1**2 + p.C30 * i1**3)
    V = Vb + Vdea + p.m * p.g * qy
    return (qx, qy, al), V, lengths


def sympy_gz_functions(p):
    """NumPy callables for Gz(l1, l2, α) = ∇_z V(q(z)) built symbolically.

    The inverse map (upper circle intersection) is written in SymPy, composed
    with the SymPy potential and differentiated; returns
    ``(gz(l1, l2, al) -> [Gza1, Gza2, Gzu], q(l1, l2, al) -> [qx, qy, α])``.
    Lambdified with common subexpressions shared (``cse=True``, an exact rewrite): the
    expanded gradient took 6 ms per point and 45 s on the 30×30×100 test grid; shared,
    0.1 ms and 1 s (2-core CPU).
    """
    (qx, qy, al), V, _ = sympy_potential(p)
    l1, l2 = sp.symbols("l1 l2", positive=True)
    c1 = sp.Matrix([-p.b + p.a * sp.cos(al), p.a * sp.sin(al)])
    c2 = sp.Matrix([p.b - p.a * sp.cos(al), -p.a * sp.sin(al)])
    e = c2 - c1
    dist = sp.sqrt(e.dot(e))
    along = (l1**2 - l2**2 + dist**2) / (2 * dist)
    h = sp.sqrt(l1**2 - along**2)
    unit = e / dist
    sgn = 1 if p.b > p.a else -1
    normal = sgn * sp.Matrix([-unit[1], unit[0]])
    xy = c1 + along * unit + h * normal
    Vz = V.subs({qx: xy[0], qy: xy[1]})
    grads = [sp.diff(Vz, v) for v in (l1, l2, al)]
    gz = sp.lambdify((l1, l2, al), grads, "numpy", cse=True)
    qf = sp.lambdify((l1, l2, al), [xy[0], xy[1], al], "numpy", cse=True)
    return (lambda a, b, c: np.array(gz(a, b, c), dtype=float)), (lambda a, b, c: np.array(qf(a, b, c), dtype=float))


def zero_dynamics_relative_residual(p, pl):
    """max over samples of |J0ᵀ f| / (|J0| max(|f|, F)) along a plan (eq. 6), f = M q̈ + D q̇ + G.

    F is the DEA force scale ``model.force_scale`` (Σ|A0 W'(λ_i)|, a few newtons): the forces
    that cancel inside G. Relative to |f| alone the measure is round-off over round-off where
    f = Jᵀu vanishes: at the 0 V pose (u = 0) |f| is 2e-13 N and |J0ᵀ f|/|J0| 6e-18 N, which
    gave 1.5e-17 or 3e-5 with G's terms summed in two orders.
    """
    import jax
    import jax.numpy as jnp

    from dejax import model, planning

    def rel(q, qd, qdd):
        f = model.mass_matrix(p) @ qdd + model.damping_matrix(p, q) @ qd + model.generalized_force(p, q)
        j0 = planning.annihilator(p, q)
        return jnp.abs(j0 @ f) / (jnp.linalg.norm(j0) * jnp.maximum(jnp.linalg.norm(f), model.force_scale(p, q)))

    return float(jax.vmap(rel)(pl.q, pl.qd, pl.qdd).max())


def input_error_by_finite_differences(p, pl, dt, every):
    """max |u − u_plan| over every ``every``-th sample, with q̇, q̈ from 6th-order central differences of
    the sampled q alone and ``u = (J Jᵀ)⁻¹ J (M q̈ + D q̇ + G)``, in NumPy."""
    import jax.numpy as jnp

    from dejax import model

    q = np.asarray(pl.q)
    c1 = np.array([-1 / 60, 3 / 20, -3 / 4, 0, 3 / 4, -3 / 20, 1 / 60]) / dt
    c2 = np.array([1 / 90, -3 / 20, 3 / 2, -49 / 18, 3 / 2, -3 / 20, 1 / 90]) / dt**2
    worst = 0.0
    for k in range(3, len(q) - 3, every):
        win = q[k - 3:k + 4]
        qd, qdd = c1 @ win, c2 @ win
        qk = jnp.array(q[k])
        J = np.asarray(model.actuation_jacobian(p, qk))
        f = (np.asarray(model.mass_matrix(p)) @ qdd + np.asarray(model.damping_matrix(p, qk)) @ qd
             + np.asarray(model.generalized_force(p, qk)))
        worst = max(worst, float(np.abs(np.linalg.solve(J @ J.T, J @ f) - np.asarray(pl.u[k])).max()))
    return worst
