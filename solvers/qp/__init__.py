"""Adapters of the external QP solvers to the workbench QP interface (:mod:`workbench.qp`), one
module per solver (registered as entry points ``workbench.qp_solvers`` in pyproject.toml).

Each backend solves the dense convex QP of :class:`workbench.qp.QP`,

    min 1/2 x'Hx + g'x   s.t.   A_eq x = b_eq,   A_in x <= b_in,   lb <= x <= ub,

through the solver's own Python API, maps the solver's status to :class:`~workbench.qp.Status`
with a map written as data (``STATUS`` in each module), reports its iteration count, and never
raises on an infeasible problem (status "infeasible"; a dual-infeasible, i.e. unbounded, problem is
reported as "infeasible" too, with ``info["infeasibility"] = "dual"``).

Defaults
--------
The solvers' own defaults are often loose (OSQP: eps 1e-3, residuals up to 1e-2; proxsuite: eps_abs
1e-5), which makes side-by-side comparisons meaningless. Every backend therefore has documented
defaults (its ``defaults`` attribute) that agree with a high-accuracy reference to 1e-6 on
well-conditioned problems; any option passes through to the solver and overrides them; an option not
in the solver's own option list (``known_options()``) raises
:class:`~workbench.errors.UnknownOptionError` (a ``TypeError``).

Sessions
--------
``backend.session(qp, **options)`` converts the matrices once and keeps the solver's workspace;
``update(qp, changed)`` writes only the changed fields through the solver's own update path (one
method per session: the update of b_eq or g alone, the closed loop, first, recognised by the identity
of ``changed``; then the general case) and ``solve()`` warm/hot-starts from the previous solve: OSQP
(update + warm start, factorisation kept while H and A stay), PIQP (data update), qpOASES (hot start
of its active set), DAQP (update, working set kept), proxsuite (update, warm start from the previous
result), Clarabel (data update of b or q; any other change builds a new solver). quadprog re-solves
from scratch with its inputs kept built (only the changed block rewritten); cvxpy re-solves
(:class:`workbench.qp.ResolveSession`). Every solver call is positional where keywords cost more.
``solve_time`` is always the solver's solve call alone; ``setup_time`` is that of the setup in a
one-shot solve and 0.0 in a session solve (the session was set up once, ``QPSolver.setup_time``;
updates are not timed: two clock reads would cost ~10 % of a DAQP update + solve, and the qp-overhead
study measures them from outside).

Modules are imported on first use of a backend, so a missing solver library breaks only its backend.
"""

from __future__ import annotations
