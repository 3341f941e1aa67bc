"""Regenerate the stored solutions the tests check against (the test suite's golden files).

* ``tests/fig4_crossing_theta.json``: the Fig. 4 input-space coefficients θ between the exact 0 V
  poses, found by ``input_space.optimise`` from ``initial_theta`` with the default settings.
* ``tests/reproduce_input_plans.json``: the task, θ and settings of ``dejax reproduce``'s two
  input-space rows (Fig. 4 and Fig. 5), planned by ``dejax.plan`` on the paper's grid.

The tests re-plan from these at the full step and check feasibility, the goal and tracking, so a
regenerated file must pass them too: run ``python -m pytest tests/test_input_space.py`` after it.
Several minutes on a 2-core CPU.

Usage: python scripts/regenerate_goldens.py [--only fig4_theta|reproduce] [--out-dir tests]
"""

import argparse
import json
import pathlib

import numpy as np

import dejax
from dejax import workspace
from dejax.planning import input_space


def fig4_theta(p: dejax.Params) -> list:
    task = input_space.make_task(p, workspace.rest_pose(p, 1), workspace.rest_pose(p, -1), 2.0)
    res = input_space.optimise(p, task, input_space.InputSpaceConfig(), quiet=False)
    if not res.success:
        raise SystemExit("the Fig. 4 optimisation did not succeed; the golden file is left as it was")
    return np.asarray(res.theta).tolist()


def reproduce_plans(p: dejax.Params) -> dict:
    from dejax._reproduce import CASES, REPRODUCE_GRID

    ws = dejax.compute_workspace(p, dejax.Grid(*REPRODUCE_GRID))
    out = {}
    for _, task, stem in CASES:
        if stem not in ("fig4", "fig5"):
            continue
        r = dejax.plan(p, ws, task, method="gradient", parametrization="input", quiet=False)
        path = r.details.path
        out[stem] = {"task": {k: np.asarray(v).tolist() for k, v in path.task._asdict().items()},
                     "theta": np.asarray(path.theta).tolist(),
                     "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in path.config._asdict().items()}}
        print(f"{stem}: success {r.success}; {r.goal}")
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=["fig4_theta", "reproduce"])
    ap.add_argument("--out-dir", default=str(pathlib.Path(__file__).resolve().parents[1] / "tests"))
    args = ap.parse_args()
    p, out = dejax.Params(), pathlib.Path(args.out_dir)
    if args.only in (None, "fig4_theta"):
        (out / "fig4_crossing_theta.json").write_text(json.dumps(fig4_theta(p)) + "\n")
        print(f"wrote {out / 'fig4_crossing_theta.json'}")
    if args.only in (None, "reproduce"):
        (out / "reproduce_input_plans.json").write_text(json.dumps(reproduce_plans(p), indent=1) + "\n")
        print(f"wrote {out / 'reproduce_input_plans.json'}")


if __name__ == "__main__":
    main()
