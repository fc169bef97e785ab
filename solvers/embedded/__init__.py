"""Portable C99 allocators generated for embedded targets: EPA (chapter 6), WPINV, RPINV, ERPINV and
WLS, with static workspaces (no malloc), libm only, double and float builds.

* :mod:`solvers.embedded.generate` - writes the sources for one (m, k) and compiles them;
* :mod:`solvers.embedded.cbind` - the compiled code loaded through ctypes (tests, studies);
* :mod:`solvers.embedded.mpc_step` - an MPC's generated QP data joined with the C EPA in one
  ``mpc_step`` (``workbench codegen mpc``), and its ctypes loader;
* the C templates ``*.c``/``*.h`` of this package (``epa.h``, ``pinv.h``, ``wls.h`` are the APIs).
"""
