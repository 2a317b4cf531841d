"""The verifier: a CasADi mirror of the laws, feasibility, deadlock, trap and bound searches,
in the loops of :mod:`mmopt.verify.rollouts`."""
