"""Printed summaries of plans: one table row per planned task, in the words of ``PlanResult``."""

from __future__ import annotations

import numpy as np

SUMMARY_HEADER = (f"{'case':44s} {'success':>8s} {'u in U':>7s} {'iter':>5s} {'max |dq| cl':>12s} "
                  f"{'u min [N]':>9s} {'u max [N]':>9s} {'v max [V]':>9s}")
"""The header of ``summary_row``'s table."""


def summary_row(case: str, r) -> str:
    """One row of the summary table for a ``PlanResult``: success, u in U, iterations, tracking, inputs."""
    rep = r.details.report
    if bool(rep.diverged):
        return (f"{case:44s} {'False':>8s} {'False':>7s} {r.iterations:>5d}   zero dynamics diverged (qx blew up); "
                "no finite plan")
    v = (float(rep.u_max) / r.params.gamma) ** 0.5 if rep.u_max > 0 else 0.0
    return (f"{case:44s} {str(r.success):>8s} {str(r.feasible):>7s} {r.iterations:>5d} {r.tracking_max:>12.3e} "
            f"{float(rep.u_min):>9.4f} {float(rep.u_max):>9.4f} {v:>9.0f}")


def input_space_note(r) -> str:
    """What an input-space plan reached: its goal, and for a move how α went (monotone or not)."""
    from .planning import input_space

    path = r.details.path
    met, note = input_space.goal_met(path)
    extra = ""
    if int(path.task.kind) == input_space.REST_TO_REST and met:
        up = float(np.sign(float(path.task.q_end[2] - path.task.q_start[2])))
        back = float(input_space.backwards_deg(r.plan.q[:, 2], up))
        extra = f"; alpha is not monotone (it moves back {back:.2f} deg in total)" if back > 0.01 else "; alpha monotone"
    elif int(path.task.kind) == input_space.REST_TO_REST:
        extra = (f"; final error dq = {np.asarray(path.end_error[:3]).round(7).tolist()} (m, m, rad), "
                 f"dq/dt = {np.asarray(path.end_error[3:]).round(6).tolist()} against "
                 f"{list(path.config.end_tol_q)} and {list(path.config.end_tol_v)}")
    start = "" if path.guess == input_space.FIRST_GUESS else f"; started from the {path.guess}"
    return f"u in U by construction, tracked to {r.tracking_max:.1e}; {note}{extra}{start}"


def counts_line(c: dict) -> str:
    """Algorithm 1's counts in one line."""
    return (f"evaluated {c['evaluated']:,} points on {c['lines']:,} lines: {c['outside_q']:,} outside Q, "
            f"{c['sign_changes']:,} roots of Gzu, {c['feasible']:,} feasible (u in U), "
            f"{c['infeasible']:,} infeasible, {c['unconverged']} unconverged, "
            f"{c['roots_outside_q']} roots outside Q")
