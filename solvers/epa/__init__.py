"""The Exterior Point Algorithm (EPA) of thesis chapter 6.

* :mod:`solvers.epa.reference` - readable NumPy implementation, step by step as in the thesis;
* :mod:`solvers.epa.core` - the same steps compiled with numba (``cache=True``), preallocated memory;
* :mod:`solvers.epa.engine` - workspace, cached factorisations, hot-start state; falls back to the
  reference with a warning when the compiled core cannot be loaded;
* :mod:`solvers.epa.backend` - solver "epa" of :mod:`workbench.qp`;
* :mod:`solvers.epa.allocator` - method "epa" of :func:`solvers.allocate` / :func:`solvers.make_allocator`;
* :mod:`solvers.epa.options` - the parameters and their defaults.
"""
