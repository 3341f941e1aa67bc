"""Batch optimisation plumbing shared by the planners: vmapped lanes and Levenberg–Marquardt."""
