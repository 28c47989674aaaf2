"""Numerical tolerances of the test-suite, in one place."""

#: Algebraic identities (prediction matrices against rollouts).
ALGEBRA = 1e-9
#: First move of the condensed QP (default OSQP settings) against an independent high-accuracy solve.
FIRST_MOVE = 1e-4
#: Finite-horizon gain against the infinite-horizon LQR gain (long horizon).
LQR_GAIN = 1e-6
#: Constraint satisfaction along closed-loop runs (solver feasibility tolerance).
FEASIBILITY = 1e-5
