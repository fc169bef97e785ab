"""What the common QP interface costs on top of each solver's native API, per call.

For ``cases`` random allocation problems of section 6.5.1 at each (m, k) (B standard normal, box
[-U(0.5,2), U(0.5,2)], W = I, feasible v; :func:`problems.ca_sets.random_cases`) in the form (6.2)
(``form="equality"``: H = 2W, A_eq = B, b_eq = v, box; or (6.1) with ``form="wls"``), each solver is
timed in two ways, ours and native interleaved case by case (which of the two runs first alternates
from call to call, so that neither side always meets the caches the other has warmed; each side's
previous result is freed inside its next timed call, see :func:`_timed`):

* one-shot: ``solve_qp(qp, solver, presolve=False)`` vs the native API building and solving the
  same problem (the same options: the adapter's documented defaults; no presolve on either side,
  unless ``presolve_defaults``);
* session: ``QPSolver(solver, qp)`` then ``steps`` updates of v (``update(b_eq=v)`` or
  ``update(g=...)``, a literal keyword as a closed loop writes it) each followed by ``solve()``,
  vs the native update + solve on the same data with the same solver calls (positional where the
  adapter calls positionally: PIQP's and proxsuite's keyword arguments cost ~0.7 us more, which
  would flatter the adapter), written as the body of a user's loop: the new vector passed in, the
  solver calls inline, the overwritten blocks kept as views. quadprog
  keeps no state: both sides keep its constraint matrix built and rewrite the changed block of its
  right-hand side (or linear term) before a new solve; Clarabel: its data update of b or q on both
  sides; cvxpy re-solves from scratch on both sides. OSQP and qpOASES: the native side is the
  public API (``osqp.OSQP``, a CasADi conic Function called with arrays); the adapter calls OSQP's
  C extension object and CasADi's ``Function.buffer()``, hence negative overheads there.

* the post-solve check (``check_solvers``, default DAQP): the same closed-loop steps, update of v
  and ``QPSolver.solve``, against update and the backend session's own solve (the check of
  :func:`workbench.qp.checked` bypassed), in blocks interleaved on one session: the cost of the
  check per step, CPU time, median of the paired differences (:func:`check_ab`).

Reported: medians of ``Solution.solve_time`` (perf_counter around the solver's solve call) and
``setup_time`` (one-shot only: a session solve reports 0), of the CPU time (``time.thread_time``)
of the whole call, ours and native, and of the per-case difference ours - native: the adapter
overhead. CPU time rather than wall time because
on a shared machine the wall time of a call includes the time the process waited for a core (the
wall times are kept in the records). Acceptable: overhead <= max(2 us, 10 % of the solver's solve time).
The native sides use the adapter's documented default options and the same dense -> CSC
conversions; qpOASES' licence banner is silenced on both sides. Default configuration: the issue's
200 cases, except ``case_limits`` for the millisecond solvers, so that it runs in ~1-2 minutes.
"""

from __future__ import annotations

import contextlib
import io
import sys
from collections.abc import Iterable
from dataclasses import dataclass, field
from time import perf_counter, thread_time

import numpy as np

from problems.ca_sets import random_cases
from workbench.qp import QP, QPSolver, get_backend, solve_qp

NAME = "qp-overhead"

SOLVERS = ["daqp", "quadprog", "piqp", "proxqp", "qpoases", "osqp", "clarabel", "cvxpy"]


@dataclass
class Config:
    cases: int = 200
    sizes: list[list[int]] = field(default_factory=lambda: [[10, 5], [50, 25], [100, 50]])
    solvers: list[str] = field(default_factory=lambda: list(SOLVERS))
    steps: int = 3  # v updates per case in the session sequence
    form: str = "equality"
    seed: int = 0
    #: fewer cases for the solvers whose calls take milliseconds (keeps the default run ~2 min)
    case_limits: dict[str, int] = field(default_factory=lambda: {"cvxpy": 20, "clarabel": 50, "qpoases": 50})
    #: one-shot: ``solve_qp(..., presolve=None)`` (each backend's default presolve) if True; the
    #: default False times the interface alone (``presolve=False``): the native side has no presolve,
    #: and the presolve's cost on a new QP (~0.05-0.2 ms) is reported by qp-robustness
    presolve_defaults: bool = False
    #: the A/B of the post-solve check: for these solvers, the same closed-loop steps (update of v +
    #: ``QPSolver.solve``) timed with the check and with it bypassed, interleaved block by block
    check_solvers: list[str] = field(default_factory=lambda: ["daqp"])
    check_cases: int = 20  # cases per size in the A/B
    check_repeats: int = 20  # blocks per side and case (which side runs first alternates)
    check_block: int = 50  # closed-loop steps per timed block


def tasks(config: Config) -> Iterable[dict]:
    for m, k in config.sizes:
        for solver in config.solvers:
            cases = min(int(config.cases), int(config.case_limits.get(solver, config.cases)))
            yield {"id": f"{solver}-m{m}-k{k}-{config.form}", "solver": solver, "m": int(m), "k": int(k),
                   "cases": cases, "steps": int(config.steps), "form": config.form,
                   "seed": int(config.seed), "presolve": None if config.presolve_defaults else False,
                   "check_ab": _check_ab_spec(config, solver, cases)}


def _check_ab_spec(config: Config, solver: str, cases: int) -> dict | None:
    if solver not in config.check_solvers:
        return None
    return {"cases": min(int(config.check_cases), cases), "repeats": int(config.check_repeats),
            "block": int(config.check_block)}


# ---------------------------------------------------------------------------------------------
# Native API baselines: what a user would write against each solver directly
# ---------------------------------------------------------------------------------------------


class _Native:
    """One solver driven through its own API: ``oneshot(qp)`` builds and solves; ``start(qp)`` then
    ``step_b_eq(qp, b_eq)`` / ``step_g(qp, g)`` updates and solves (``qp``, the QP after the move,
    only for the solvers that re-solve from scratch). A step is written as a user would write the
    loop body: it gets the new vector as the adapter does (not through a QP object), makes the
    solver calls inline (no call of ``solve``) and keeps the blocks it overwrites as views (no index
    arithmetic), so that the adapter is charged for all of its own layers."""

    def __init__(self, options: dict) -> None:
        self.options = options

    def oneshot(self, qp: QP):
        self.start(qp)
        return self.solve()

    def step_b_eq(self, qp: QP, value: np.ndarray):
        self.start(qp)
        return self.solve()

    step_g = step_b_eq

    def stepper(self, changed: str):
        """The bound step for the changed field ("b_eq" or "g"), chosen outside the timed call."""
        return getattr(self, "step_" + changed)

    @staticmethod
    def x_of(result) -> np.ndarray:
        """The primal solution in what ``solve``/``oneshot`` returned (for the tests)."""
        return np.asarray(result, dtype=float)


class _NativeOSQP(_Native):
    def start(self, qp):
        import osqp
        import scipy.sparse as sp

        # dense -> CSC directly: scipy's sparse vstack / triu cost ~100 us at these sizes
        A = sp.csc_matrix(np.vstack([qp.A_eq, qp.A_in, np.eye(qp.n)]))
        self.l = np.concatenate([qp.b_eq, np.full(qp.n_in, -np.inf), qp.lb])
        self.u = np.concatenate([qp.b_eq, qp.b_in, qp.ub])
        self.l_eq, self.u_eq = self.l[:qp.n_eq], self.u[:qp.n_eq]
        self.s = osqp.OSQP(algebra="builtin")
        self.s.setup(sp.csc_matrix(np.triu(qp.H)), qp.g, A, self.l, self.u, **self.options)

    def solve(self):
        return self.s.solve(raise_error=False)

    @staticmethod
    def x_of(result):
        return result.x

    def step_g(self, qp, g):
        self.s.update(q=g)
        return self.s.solve(raise_error=False)

    def step_b_eq(self, qp, b_eq):
        self.l_eq[...] = self.u_eq[...] = b_eq
        self.s.update(l=self.l, u=self.u)
        return self.s.solve(raise_error=False)


class _NativePIQP(_Native):
    def start(self, qp):
        import piqp

        self.s = piqp.DenseSolver()
        for key, value in self.options.items():
            setattr(self.s.settings, key, value)
        A = np.asfortranarray(qp.A_eq) if qp.n_eq else None
        self.s.setup(qp.H.T, qp.g, A, qp.b_eq if qp.n_eq else None, None, None, None, qp.lb, qp.ub)

    def solve(self):
        self.s.solve()
        return self.s.result.x.copy()

    def step_g(self, qp, g):
        s = self.s
        s.update(None, g)  # positional, as the adapter (keywords cost ~0.7 us more)
        s.solve()
        return s.result.x.copy()

    def step_b_eq(self, qp, b_eq):
        s = self.s
        s.update(None, None, None, b_eq)
        s.solve()
        return s.result.x.copy()


class _NativeDAQP(_Native):
    def _data(self, qp):
        self.bu = np.concatenate([qp.ub, qp.b_eq, qp.b_in])
        self.bl = np.concatenate([qp.lb, qp.b_eq, np.full(qp.n_in, -np.inf)])
        self.sense = np.zeros(self.bu.size, dtype=np.int32)
        self.sense[qp.n:qp.n + qp.n_eq] = 5
        self.A = np.vstack([qp.A_eq, qp.A_in])

    def oneshot(self, qp):
        import daqp

        self._data(qp)
        return daqp.solve(qp.H, qp.g, self.A, self.bu, self.bl, self.sense, **self.options)

    def start(self, qp):
        import daqp

        self._data(qp)
        if self.A.shape[0] == 0:  # Model.update fails on a 0-row A
            self.A = np.zeros((1, qp.n))
            self.bu, self.bl = np.r_[self.bu, np.inf], np.r_[self.bl, -np.inf]
            self.sense = np.r_[self.sense, np.int32(0)].astype(np.int32)
        n, k = qp.n, qp.n_eq
        self.bu_eq, self.bl_eq = self.bu[n:n + k], self.bl[n:n + k]
        self.model = daqp.Model()
        if self.options:
            self.model.settings = self.options
        self.model.setup(qp.H, qp.g, self.A, self.bu, self.bl, self.sense)

    def solve(self):
        return self.model.solve()

    @staticmethod
    def x_of(result):
        return result[0]

    def step_g(self, qp, g):
        model = self.model
        model.update(None, g, None, None, None)
        return model.solve()

    def step_b_eq(self, qp, b_eq):
        self.bu_eq[...] = self.bl_eq[...] = b_eq
        model = self.model
        model.update(None, None, None, self.bu, self.bl)
        return model.solve()


class _NativeProxQP(_Native):
    def start(self, qp):
        import proxsuite

        self.s = proxsuite.proxqp.dense.QP(qp.n, qp.n_eq, qp.n_in, True)
        for key, value in self.options.items():
            if key != "time_limit":  # the adapter's own option (proxsuite has no time limit)
                setattr(self.s.settings, key, value)
        self.s.init(qp.H, qp.g, qp.A_eq, qp.b_eq, qp.A_in, np.full(qp.n_in, -np.inf), qp.b_in, qp.lb, qp.ub)
        self.first = True

    def solve(self):
        self.s.solve()
        if self.first:
            import proxsuite

            self.s.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            self.first = False
        return self.s.results.x.copy()

    def step_g(self, qp, g):  # after the first solve (start's): warm-started from the previous result
        s = self.s
        s.update(None, g)  # positional, as the adapter (keywords cost ~0.8 us more)
        s.solve()
        return s.results.x.copy()

    def step_b_eq(self, qp, b_eq):
        s = self.s
        s.update(None, None, None, b_eq)
        s.solve()
        return s.results.x.copy()


class _NativeQuadprog(_Native):
    def start(self, qp):
        import quadprog

        self._solve = quadprog.solve_qp
        fin_in, fin_ub, fin_lb = np.isfinite(qp.b_in), np.isfinite(qp.ub), np.isfinite(qp.lb)
        eye = np.eye(qp.n)
        self.C = np.vstack([qp.A_eq, -qp.A_in[fin_in], -eye[fin_ub], eye[fin_lb]]).T
        self.b = np.concatenate([qp.b_eq, -qp.b_in[fin_in], -qp.ub[fin_ub], qp.lb[fin_lb]])
        self.H, self.a, self.meq = qp.H, -qp.g, qp.n_eq
        self.b_eq = self.b[:qp.n_eq]

    def solve(self):
        try:
            return self._solve(self.H, self.a, self.C, self.b, self.meq)
        except ValueError:
            return None

    # quadprog keeps no state: a new solve with C kept and the changed block of b (or a) rewritten
    def step_g(self, qp, g):
        self.a = -g
        try:
            return self._solve(self.H, self.a, self.C, self.b, self.meq)
        except ValueError:
            return None

    def step_b_eq(self, qp, b_eq):
        self.b_eq[...] = b_eq
        try:
            return self._solve(self.H, self.a, self.C, self.b, self.meq)
        except ValueError:
            return None

    @staticmethod
    def x_of(result):
        return result[0]


class _NativeClarabel(_Native):
    def start(self, qp):
        import clarabel
        import scipy.sparse as sp

        settings = clarabel.DefaultSettings()
        for key, value in self.options.items():
            setattr(settings, key, value)
        fin_in, fin_ub, fin_lb = np.isfinite(qp.b_in), np.isfinite(qp.ub), np.isfinite(qp.lb)
        eye = np.eye(qp.n)
        A = np.vstack([qp.A_eq, qp.A_in[fin_in], eye[fin_ub], -eye[fin_lb]])
        b = np.concatenate([qp.b_eq, qp.b_in[fin_in], qp.ub[fin_ub], -qp.lb[fin_lb]])
        cones = ([clarabel.ZeroConeT(qp.n_eq)] if qp.n_eq else []) + [clarabel.NonnegativeConeT(A.shape[0] - qp.n_eq)]
        self.s = clarabel.DefaultSolver(sp.csc_matrix(np.triu(qp.H)), qp.g, sp.csc_matrix(A), b, cones, settings)
        self.b, self.b_eq = b, b[:qp.n_eq]

    def step_g(self, qp, g):
        self.s.update(q=g)
        return self.s.solve()

    def step_b_eq(self, qp, b_eq):
        self.b_eq[...] = b_eq
        self.s.update(b=self.b)
        return self.s.solve()

    def solve(self):
        return self.s.solve()

    @staticmethod
    def x_of(result):
        return np.asarray(result.x)


class _NativeCvxpy(_Native):
    def start(self, qp):
        import cvxpy as cp

        self.solver = get_backend("cvxpy").solver_name
        self.solve_options = self.options
        x = cp.Variable(qp.n)
        cons = [qp.A_eq @ x == qp.b_eq] if qp.n_eq else []
        cons += [x <= qp.ub, x >= qp.lb]
        self.problem = cp.Problem(cp.Minimize(0.5 * cp.quad_form(x, cp.psd_wrap(qp.H)) + qp.g @ x), cons)

    def solve(self):
        self.problem.solve(solver=self.solver, **self.solve_options)
        return self.problem.variables()[0].value


class _NativeQPOASES(_Native):
    """The standard CasADi way: a conic Function called with NumPy arrays (hot-starts across calls
    on the same Function, as its memory is reused)."""

    def start(self, qp):
        import casadi

        n, nc = qp.n, max(qp.n_eq + qp.n_in, 1)
        sparsity = {"h": casadi.Sparsity.dense(n, n), "a": casadi.Sparsity.dense(nc, n)}
        with contextlib.redirect_stdout(io.StringIO()):  # qpOASES' licence banner
            self.f = casadi.conic("q", "qpoases", sparsity, self.options)
        A = np.vstack([qp.A_eq, qp.A_in]) if qp.n_eq + qp.n_in else np.zeros((1, n))
        self.lba = np.concatenate([qp.b_eq, np.full(qp.n_in, -np.inf)]) if qp.n_eq + qp.n_in else -np.inf * np.ones(1)
        self.uba = np.concatenate([qp.b_eq, qp.b_in]) if qp.n_eq + qp.n_in else np.inf * np.ones(1)
        self.lba_eq, self.uba_eq = self.lba[:qp.n_eq], self.uba[:qp.n_eq]
        self.data = {"h": qp.H, "g": qp.g, "a": A, "lbx": qp.lb, "ubx": qp.ub}
        self.first = True

    def solve(self):
        if self.first:
            self.first = False
            with contextlib.redirect_stdout(io.StringIO()):
                return self.f(lba=self.lba, uba=self.uba, **self.data)
        return self.f(lba=self.lba, uba=self.uba, **self.data)

    @staticmethod
    def x_of(result):
        return result["x"].full().ravel()

    def step_g(self, qp, g):  # after the first call (start's solve, which silences the banner)
        self.data["g"] = g
        return self.f(lba=self.lba, uba=self.uba, **self.data)

    def step_b_eq(self, qp, b_eq):
        self.lba_eq[...] = self.uba_eq[...] = b_eq
        return self.f(lba=self.lba, uba=self.uba, **self.data)


NATIVE = {"osqp": _NativeOSQP, "piqp": _NativePIQP, "daqp": _NativeDAQP, "proxqp": _NativeProxQP,
          "quadprog": _NativeQuadprog, "clarabel": _NativeClarabel, "cvxpy": _NativeCvxpy, "qpoases": _NativeQPOASES}


# ---------------------------------------------------------------------------------------------
# One task: one solver at one size
# ---------------------------------------------------------------------------------------------


def _sequence(case, qp: QP, form: str, steps: int, rng) -> list[tuple[str, QP, np.ndarray]]:
    """``steps`` small moves of v: (the changed field, the QP after the move, its new value);
    v enters (6.2) as b_eq and (6.1) through g."""
    out, v = [], case.v
    changed = "b_eq" if form == "equality" else "g"
    for _ in range(steps):
        v = v + 0.01 * np.linalg.norm(v) / np.sqrt(v.size) * rng.standard_normal(v.size)
        value = getattr(case.problem.to_qp(v, form=form), changed)
        new = qp.replace(**{changed: value})
        out.append((changed, new, getattr(new, changed)))
    return out


def _timed(kept: list, call, *args, **kwargs) -> tuple[float, float]:
    """(wall seconds, CPU seconds of this thread) of ``call(*args, **kwargs)``; the result replaces
    ``kept[0]`` inside the timed window. The CPU time does not count the time the process waits for
    a core, so ours - native stays meaningful on a busy machine. Keeping the result: each side
    frees its previous result inside its own call, alike (a loop that rebinds its Solution, or a
    native result, frees the previous one just so);
    dropping the native's outside the window would charge that cost to the adapter alone."""
    wall, cpu = perf_counter(), thread_time()
    kept[0] = call(*args, **kwargs)
    cpu, wall = thread_time() - cpu, perf_counter() - wall
    return wall, cpu


def _pair(ours: tuple, native: tuple, ours_first: bool, kept: tuple[list, list],
          **ours_kwargs) -> tuple[tuple, tuple]:
    """(_timed of ours, _timed of native), each given as (callable, *args), run in the given order;
    the results land in ``kept`` = (ours, native)."""
    if ours_first:
        mine = _timed(kept[0], *ours, **ours_kwargs)
        return mine, _timed(kept[1], *native)
    base = _timed(kept[1], *native)
    return _timed(kept[0], *ours, **ours_kwargs), base


def _record(t: dict, prefix: str, sol, ours: tuple, base: tuple) -> None:
    t[prefix + "solve"].append(sol.solve_time)
    if prefix + "setup" in t:
        t[prefix + "setup"].append(sol.setup_time)
    t[prefix + "ours_wall"].append(ours[0])
    t[prefix + "native_wall"].append(base[0])
    t[prefix + "ours"].append(ours[1])
    t[prefix + "native"].append(base[1])
    t[prefix + "diff"].append(ours[1] - base[1])


# the update written with a literal keyword, as a closed loop writes it (``update(**fields)``
# would charge the adapter ~0.35 us for unpacking a dict that the native side never builds)
def _update_b_eq_and_solve(session: QPSolver, value):
    session.update(b_eq=value)
    return session.solve()


def _update_g_and_solve(session: QPSolver, value):
    session.update(g=value)
    return session.solve()


_UPDATE_AND_SOLVE = {"b_eq": _update_b_eq_and_solve, "g": _update_g_and_solve}


# The A/B of the post-solve check: a block of closed-loop steps (update with a literal keyword, then
# solve) through ``QPSolver.solve`` (checked) or through the backend session's own solve, which
# ``QPSolver.solve`` wraps (the check bypassed). Both sides bind the solve method once, so the only
# difference between them is the check (with its call of QPSolver.solve).
def _block_b_eq(session: QPSolver, solve, values: list) -> None:
    for value in values:
        session.update(b_eq=value)
        sol = solve()  # noqa: F841 - rebound per step, as a loop does
    return None


def _block_g(session: QPSolver, solve, values: list) -> None:
    for value in values:
        session.update(g=value)
        sol = solve()  # noqa: F841
    return None


_BLOCK = {"b_eq": _block_b_eq, "g": _block_g}


def check_ab(spec: dict) -> dict:
    """Per-step CPU time of closed-loop steps with the post-solve check and with it bypassed, at
    ``spec``'s solver and size: for each of ``check_ab["cases"]`` cases, one session, a sequence of
    ``block`` moves of v, then ``repeats`` pairs of blocks (the same steps on the same session: each
    block ends at the last v, so both sides start from the same state), which side runs first
    alternating. Returns the medians over the blocks (per step) and the median of the paired
    differences checked - bypassed, and how many checked steps were "solved"."""
    ab = spec["check_ab"]
    solver, m, k, form = spec["solver"], spec["m"], spec["k"], spec["form"]
    rng = np.random.default_rng((spec["seed"], m, k, 7))
    on, off, diff = [], [], []
    solved = steps = 0
    for case in random_cases(spec["seed"], m, k, ab["cases"]):
        qp = case.problem.to_qp(case.v, form=form)
        sequence = _sequence(case, qp, form, ab["block"], rng)
        changed, values = sequence[0][0], [value for _, _, value in sequence]
        session = QPSolver(solver, qp)
        block = _BLOCK[changed]
        for value in values:  # warm-up pass (compiles the check, fills the caches); counts statuses
            session.update(**{changed: value})
            solved += session.solve().status == "solved"
            steps += 1
        sides = {True: session.solve, False: session._session_solve}
        for r in range(ab["repeats"]):
            times = {}
            for checked in ((True, False) if r % 2 else (False, True)):
                start = thread_time()
                block(session, sides[checked], values)
                times[checked] = (thread_time() - start) / len(values)
            on.append(times[True])
            off.append(times[False])
            diff.append(times[True] - times[False])
    return {"checked": float(np.median(on)), "bypassed": float(np.median(off)), "diff": float(np.median(diff)),
            "blocks": len(diff), "block": ab["block"], "solved": int(solved), "steps": int(steps)}


def run_task(spec: dict) -> dict:
    solver, m, k, form, steps = spec["solver"], spec["m"], spec["k"], spec["form"], spec["steps"]
    backend = get_backend(solver)
    native = NATIVE[solver](backend.defaults)
    rng = np.random.default_rng((spec["seed"], m, k, SOLVERS.index(solver) if solver in SOLVERS else 99))
    t = {p + key: [] for p in ("", "s_") for key in ("solve", "setup", "ours_wall", "native_wall", "ours", "native",
                                                     "diff") if p + key != "s_setup"}
    solved = 0
    s_iterations = []
    ours_first = True
    for case in random_cases(spec["seed"], m, k, spec["cases"]):
        qp = case.problem.to_qp(case.v, form=form)
        sequence = _sequence(case, qp, form, steps, rng)
        # one-shot
        ours_first = not ours_first
        kept = ([None], [None])
        ours, base = _pair((solve_qp, qp), (native.oneshot, qp), ours_first, kept, solver=solver,
                           presolve=spec.get("presolve", False))
        sol = kept[0][0]
        _record(t, "", sol, ours, base)
        solved += sol.status == "solved"
        # session: build once, then the v sequence (the first solve is the cold start, not timed)
        session = QPSolver(solver, qp)
        native.start(qp)
        kept = ([session.solve()], [native.solve()])
        for changed, new_qp, value in sequence:
            ours_first = not ours_first
            ours, base = _pair((_UPDATE_AND_SOLVE[changed], session, value),
                               (native.stepper(changed), new_qp, value), ours_first, kept)
            _record(t, "s_", kept[0][0], ours, base)
            s_iterations.append(kept[0][0].iterations)
    timing = {key: float(np.median(values)) for key, values in t.items()}
    return {"id": spec["id"], "solver": solver, "m": m, "k": k, "form": form, "cases": spec["cases"],
            "solved": int(solved), "session_mean_iterations": float(np.mean(s_iterations)), "timing": timing,
            "check": check_ab(spec) if spec.get("check_ab") else None}


# ---------------------------------------------------------------------------------------------
# Summary
# ---------------------------------------------------------------------------------------------


def _limit(solve: float) -> float:
    """The acceptable overhead: 2 us or 10 % of the solver's solve time, whichever is larger (less than a
    closed loop at 1 kHz would notice, and small against the solve)."""
    return max(2e-6, 0.1 * solve)


def _within(overhead: float, solve: float) -> str:
    return "yes" if overhead <= _limit(solve) else "no"


def _us(x: float) -> float:
    return round(1e6 * x, 1)


def summarize(records: list[dict], config: Config) -> dict:
    rows, session_rows = [], []
    order = {s: i for i, s in enumerate(SOLVERS)}
    for r in sorted(records, key=lambda r: (r["m"], order.get(r["solver"], 99))):
        t = r["timing"]
        rows.append({"m": r["m"], "k": r["k"], "solver": r["solver"], "solved": f"{r['solved']}/{r['cases']}",
                     "solve_us": _us(t["solve"]), "setup_us": _us(t["setup"]), "ours_us": _us(t["ours"]),
                     "native_us": _us(t["native"]), "overhead_us": _us(t["diff"]),
                     "limit_us": _us(_limit(t["solve"])), "within limit": _within(t["diff"], t["solve"])})
        session_rows.append({"m": r["m"], "k": r["k"], "solver": r["solver"],
                             "iterations": round(r["session_mean_iterations"], 1), "solve_us": _us(t["s_solve"]),
                             "ours_us": _us(t["s_ours"]),
                             "native_us": _us(t["s_native"]), "overhead_us": _us(t["s_diff"]),
                             "limit_us": _us(_limit(t["s_solve"])), "within limit": _within(t["s_diff"], t["s_solve"])})
    notes = [
        f"{config.cases} random allocation QPs per size (fewer for {config.case_limits}: see 'solved'), "
        f"form {config.form!r}, seed {config.seed}; medians. "
        "solve/setup = Solution.solve_time/setup_time (perf_counter around the solver's solve call; "
        "conversion and setup); ours/native = CPU time (time.thread_time) of the whole call, which a "
        "busy machine does not inflate (wall times are in the records); overhead = median over cases of "
        "ours - native. "
        "Within limit: overhead <= limit = max(2 us, 10 % of solve).",
        f"Session: QPSolver built once per case, then {config.steps} updates of v (b_eq in (6.2), g in (6.1)), each "
        "update + solve; native = the solver's own update + solve on the same data, with the same solver "
        "calls. quadprog: both sides keep C built and rewrite the changed block of b (or a); clarabel: its "
        "data update of b or q on both sides; cvxpy re-solves from scratch on both sides. osqp native = the "
        "osqp.OSQP wrapper; the adapter calls its C extension object (the wrapper builds a namespace of "
        "~25 info fields per solve), hence negative overheads. qpoases native = a CasADi conic Function called with "
        "NumPy arrays; the adapter uses Function.buffer(), hence negative overheads.",
    ]
    check_rows = [_check_row(r) for r in sorted(records, key=lambda r: (r["m"], order.get(r["solver"], 99)))
                  if r.get("check")]
    if check_rows:
        notes.append(
            f"Post-solve check: per case one session and {config.check_block} moves of v, then "
            f"{config.check_repeats} pairs of blocks of those steps on {config.check_cases} cases per size: "
            "update + QPSolver.solve (checked) against update + the backend session's own solve (the "
            "check bypassed), interleaved, which side runs first alternating; CPU time per step, medians "
            "over the blocks; check = median of the paired differences. 'solved' counts the checked "
            "steps of a warm-up pass.")
    tables = {"solve_qp: one-shot": rows, "QPSolver: update + solve": session_rows}
    if check_rows:
        tables["post-solve check: cost per closed-loop step"] = check_rows
    return {"tables": tables,
            "figures": _figures(rows, session_rows), "notes": notes}


def _check_row(record: dict) -> dict:
    c = record["check"]
    return {"m": record["m"], "k": record["k"], "solver": record["solver"], "solved": f"{c['solved']}/{c['steps']}",
            "blocks": c["blocks"], "checked_us": round(1e6 * c["checked"], 2),
            "bypassed_us": round(1e6 * c["bypassed"], 2), "check_us": round(1e6 * c["diff"], 2)}


def _figures(rows: list[dict], session_rows: list[dict]) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    data = []
    for ax, table, title in ((axes[0], rows, "solve_qp (one-shot)"), (axes[1], session_rows, "QPSolver update+solve")):
        sizes = sorted({(r["m"], r["k"]) for r in table})
        solvers = [s for s in SOLVERS if any(r["solver"] == s for r in table)]
        width = 0.8 / max(len(sizes), 1)
        for j, size in enumerate(sizes):
            values = [next((r["ours_us"] for r in table if (r["m"], r["k"]) == size and r["solver"] == s), np.nan)
                      for s in solvers]
            ax.bar(np.arange(len(solvers)) + j * width, values, width, label=f"(m, k) = {size}")
            data += [{"path": title, "m": size[0], "k": size[1], "solver": s, "ours_us": v}
                     for s, v in zip(solvers, values)]
        ax.set_xticks(np.arange(len(solvers)) + 0.4 - width / 2, solvers, rotation=45)
        ax.set_yscale("log")
        ax.set_title(title)
    axes[0].set_ylabel("median CPU time per call, ours (time.thread_time, us)")
    axes[0].legend()
    fig.tight_layout()
    return {"qp_overhead_times": (fig, data)}


if __name__ == "__main__":
    from workbench.runner import print_serial_run

    print_serial_run(sys.modules[__name__], Config())
