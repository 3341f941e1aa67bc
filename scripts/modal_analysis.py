"""Modal frequencies and damping ratios of the default robot at its 0 V poses.

Linearises eq. (1) about the 0 V tilted equilibrium (found by minimising V)
and the straight pose, and prints each mode's natural frequency [Hz] and
damping ratio. This is how the damping defaults in ``dejax.Params`` were
chosen (a damping ratio of roughly 0.1–0.3 in the slow modes).

Usage: python scripts/modal_analysis.py [--params FILE]
"""

import argparse

import numpy as np

import dejax
from dejax import model, workspace


def modes(p, q):
    M = np.asarray(model.mass_matrix(p))
    K = np.asarray(model.stiffness(p, q, np.zeros(2)))
    D = np.asarray(model.damping_matrix(p, q))
    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((3, 3)), np.eye(3)], [-Minv @ K, -Minv @ D]])
    lam = np.linalg.eigvals(A)
    lam = lam[np.imag(lam) >= 0]
    return sorted(lam, key=lambda s: abs(s))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--params", help="JSON parameter file (defaults otherwise)")
    args = ap.parse_args()
    p = dejax.load_params(args.params) if args.params else dejax.Params()
    for name, q in [("0 V tilted", workspace.rest_pose(p, side=+1)),
                    ("straight", workspace.rest_pose(p, side=0))]:
        print(f"{name} pose q = {np.asarray(q)}")
        for s in modes(p, q):
            wn = abs(s)
            if s.real > 1e-9 and abs(s.imag) < 1e-9:
                print(f"   unstable real mode, growth {s.real:8.2f} 1/s")
            else:
                print(f"   f_n = {wn / 2 / np.pi:8.2f} Hz   zeta = {-s.real / wn:6.3f}")


if __name__ == "__main__":
    main()
