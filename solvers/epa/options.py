"""EPA's tuning parameters, their defaults and their packing for the compiled core.

The thesis names the parameters (imax, epsilon, N, kappa_max, gamma_H, f_offset, delta_1, delta_2,
epsilon_g, epsilon_H) but publishes no values; the defaults here are our choice, documented per field
and exercised by the tests. Scale-dependent thresholds are relative: ``grad_tol``, ``progress_tol``
and ``feas_tol`` are multiplied by ``scale = 1 + max |b_i|`` over the finite rows of (6.9d), so that
EPA behaves the same for u in volts or in kilovolts.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from workbench.errors import InvalidValueError, UnknownOptionError
from workbench.qp import Status

__all__ = ["DEFAULT_OPTIONS", "EPAOptions", "INFEASIBLE_MODES", "PRESETS", "STATUS_NAMES"]

#: Infeasibility handlings of 6.2.4: projection onto the box (6.15), gradient projection (6.33) after it,
#: or "auto", the thesis' path: the projection, followed by gradient projection only when the
#: singular values of Wv B are not all equal (the projection alone is then not the minimiser of (6.3):
#: Theorem 6.2.1 with the factorisation (6.32), Remark 6.2.2).
INFEASIBLE_MODES = ("auto", "projection", "gradient_projection")

#: The compiled core's status codes (its return value and info[INFO_STATUS]); codes from
#: NOT_POSITIVE_DEFINITE on are input errors, raised in Python by the engine.
SOLVED, INFEASIBLE, MAX_ITER, NUMERICAL_ERROR = 0, 1, 2, 3
NOT_POSITIVE_DEFINITE, RANK_DEFICIENT = 10, 11
#: Core status codes -> workbench.qp.Status members (str-valued; members, not strings, so that
#: building a Solution needs no enum lookup).
STATUS_NAMES = {SOLVED: Status.SOLVED, INFEASIBLE: Status.INFEASIBLE, MAX_ITER: Status.MAX_ITER,
                NUMERICAL_ERROR: Status.NUMERICAL_ERROR}

#: The optimality certificate of a "solved" exterior path (reference.certified_optimum, and the core's
#: _certified in step 5): active-set passes; the relative shift of A_S A_S' when the active rows are
#: dependent; the relative size of a multiplier of the wrong sign; the feasibility tolerance relative
#: to the data's scale; the rounding allowance of the residuals, in eps times the residuals' scale.
POLISH_PASSES = 4
POLISH_SHIFT = 1e-13
POLISH_SIGN_TOL = 1e-9
POLISH_TOL = 1e-7
POLISH_ROUNDING = 16.0

# --- How Python talks to the compiled core: named slots of the heads of its two workspaces ----------
#: Integer slots (iopt, the head of the int64 workspace). The first four hold options (pack()), the
#: others state that the engine sets or the core keeps between calls.
I_MAX_ITER, I_NEWTON_STEPS, I_WINDOW, I_GP_MAX_ITER = 0, 1, 2, 3
I_REFACTOR = 4  # in: bit 1 W / A_eq changed, bit 2 A_in changed (REFACTOR_ALL: both, or the first call)
I_GP_MODE = 5  # in: the infeasibility handling, infeasible_code()
I_S_VALID = 6  # in/out: 1 when the workspace holds S = 2 A'VA for the violated set it marks
I_N_VALID = 7  # in/out: bit 1 when it holds N of the current factorisation, bit 2 A_in N
I_HOT = 8  # in: 1 hot start (6.3.5) from x and info[INFO_ALPHA] as the last call left them
I_DIAGONAL = 9  # out: 1 when W is diagonal (set at the factorisation)
I_M_VALID = 10  # in/out: 1 when the workspace holds the session's M of u0
I_C_VALID = 11  # in/out: 1 when it holds the session's c_u parts of u0
I_FACTOR_GIVEN = 12  # in: 1 when H is a lower-triangular factor L of W / wscale (W = wscale L L'), not W
IOPT_LEN = 13
REFACTOR_NONE, REFACTOR_INEQUALITIES, REFACTOR_ALL = 0, 2, 3
#: Float slots (fopt, the head of the float workspace): the float options in pack()'s order ...
(F_GRAD_TOL, F_PROGRESS_TOL, F_KAPPA_MAX, F_ALPHA_INIT, F_F_OFFSET, F_HOT_SHRINK, F_HOT_ALPHA_FACTOR, F_FEAS_TOL,
 F_GP_TOL, F_GP_SHIFT, F_RANK_TOL, F_HOT_ALPHA_MIN, F_VIOLATION_TOL, F_EQUAL_SV_TOL) = range(14)
FOPT_LEN = 14
#: ... then W's scale (W = wscale H), the info the core reports (INFO_LEN slots), then x (m - k).
WSCALE = FOPT_LEN
INFO = WSCALE + 1
INFO_ALPHA, INFO_STATUS, INFO_EXTERIOR, INFO_GP, INFO_NEWTON = range(5)
INFO_LEN = 5
HEAD = INFO + INFO_LEN
#: The options in their slots (pack() writes them in this order).
INT_OPTIONS = ("max_iter", "newton_steps", "progress_window", "gp_max_iter")
FLOAT_OPTIONS = ("grad_tol", "progress_tol", "kappa_max", "alpha_init", "f_offset", "hot_shrink", "hot_alpha_factor",
                 "feas_tol", "gp_tol", "gp_shift", "rank_tol", "hot_alpha_min", "violation_tol", "equal_sv_tol")


@dataclass(frozen=True)
class EPAOptions:
    """Parameters of Algorithm 1 and of the gradient-projection stage 6.3.6.

    Attributes
    ----------
    max_iter : imax, the limit of exterior-point iterations (Algorithm 1, step 4).
    newton_steps : Newton steps tried per iteration before it counts as failed (section 6.4: "EPA
        repeats computing Newton steps for a number of times N > 1"); the failed steps are discarded.
    grad_tol : epsilon of step 4.2: a Newton point x is the minimiser of P_alpha when
        ||grad P_alpha(x)||_2 < grad_tol * scale.
    progress_tol, progress_window : the minimum-progress criterion of 6.3.1: stop after a
        successful iteration when ||x_i - x_{i-N}||_inf <= progress_tol * scale, N = progress_window,
        over the last N successful iterations (our reading: counting the failed ones, whose x is
        unchanged, let a success right after a failure, whose alpha (6.44) is close to alpha_ok, stop a
        feasible m = 500 problem of Table 6.7 as "infeasible" with newton_steps = 6). This criterion is what ends
        an unattainable v: v(x_alpha) stays positive, so (6.43) only halves alpha and x_alpha - x* =
        O(alpha) converges linearly (x_i - x_{i-2} is about three times the remaining error). The
        default 1e-9 gives accurate solutions (the QP interface's 1e-6 agreement; a coarse stop
        also ended feasible QPs with general inequalities short of Psi, reported "infeasible"). The
        preset ``preset="thesis"`` (:data:`PRESETS`) sets 5e-4, chosen to meet the thesis' iteration
        counts: (6.64) with v_inf takes 11 exterior iterations (Tables 6.2, 6.3: 11), the random
        (10, 5) infeasible cells 11-13 on average
        (Table 6.4: 12.6-18.5); the remaining error of u*_E costs at most 5e-7 relative in d(u, v)
        (6.3) after the projection (measured on 200 random (10, 5) cells with equal singular values,
        2e-9 on (6.64)), far inside the 0.01 % of 6.5.1, and the gradient projection, when it follows,
        removes it. Feasible v end earlier, by ``violation_tol`` (alpha falls superlinearly there).
    violation_tol : our additional stop: after a successful iteration whose x violates (6.9b) by at
        most violation_tol * scale, the exterior path has reached Psi (x = x*_Q to that accuracy).
    kappa_max : (6.42): Hessian modification when the condition number estimate
        (max_i L_ii / min_i L_ii)^2 of the Cholesky factor L of H_P reaches kappa_max (or the
        factorisation fails); then gamma_H = max_i (H_P)_ii / kappa_max.
    alpha_init : alpha_0 of 6.3.5 (cold start x = 0, alpha_0 = 2, then (6.43)).
    f_offset : f+(x) = f(x) + f_offset in (6.43) with f_offset = f_offset_option - c0, so that
        f+(x) = x'Qx + c'x + f_offset_option >= f_offset_option > 0 (min f = c0 at x = 0 since Q = I, c = 0).
        Consequence on QPs whose objective dropped a large constant (the (6.1) form, gamma = 1e6):
        alpha starts near 1 and (6.43) halves it about log2(gamma) times before v(x) carries weight,
        about 30 exterior iterations on random (10, 5) cells. An offset of the cost's magnitude,
        f+(0) = max(1, |c0|), cut that to 6 but then alpha_1 ~ 1e-9 and the absolute gradient test
        accepted non-minimisers (13 of 200 feasible cells failed 6.5.1); a test tight enough for that
        (1e-13) stalls at rounding level at m = 500, and a relative one stalls on feasible ends. Kept.
    hot_shrink, hot_alpha_factor : delta_1 in (0, 1) and delta_2 > 1 of the hot start 6.3.5.
    hot_alpha_min : lower limit of the hot-start alpha_1 = max(delta_2 alpha, hot_alpha_min) (our
        safeguard): the final alpha of a solve is often below 1e-15, and for such an alpha every point
        of Psi passes the gradient test of step 4.2 (there grad P_alpha = 2 alpha x), so a hot start
        from it could stop at a feasible but non-optimal point. The default, 1000 grad_tol, keeps
        2 alpha ||x|| far above the gradient threshold.
    feas_tol : u_E counts as inside Omega (and A_in u_E <= b_in) when its largest violation is
        below feas_tol * scale (Algorithm 1, step 5).
    gp_max_iter, gp_tol : iteration limit and epsilon of the gradient-projection stop (6.54),
        |u_H^(j) - u_H^(j-1)| < gp_tol * (1 + max |u|).
    gp_shift : epsilon_H of (6.52), relative to max_i G_ii.
    rank_tol : A_eq B_W' is rank deficient when min |R_ii| <= rank_tol * max |R_ii| (6.37).
    equal_sv_tol : ``infeasible="auto"`` skips the gradient projection when the singular values of
        G_B = Wv B are equal: max |K - s I| <= equal_sv_tol * s for K = G_B G_B', s = trace(K) / k.
        (6.64) has 1.5e-8 (its B is given with rounded fractions); the projection then misses the
        minimum of (6.3) by O(equal_sv_tol) relative, far below 6.5.1's 0.01 %.
    """

    max_iter: int = 100
    newton_steps: int = 10
    grad_tol: float = 1e-10
    progress_tol: float = 1e-9
    progress_window: int = 2
    violation_tol: float = 1e-12
    kappa_max: float = 1e12
    alpha_init: float = 2.0
    f_offset: float = 1.0
    hot_shrink: float = 0.9
    hot_alpha_factor: float = 10.0
    hot_alpha_min: float = 1e-7
    feas_tol: float = 1e-9
    gp_max_iter: int = 500
    gp_tol: float = 1e-10
    gp_shift: float = 1e-9
    rank_tol: float = 1e-12
    equal_sv_tol: float = 1e-6

    @classmethod
    def build(cls, **options) -> EPAOptions:
        """Options from keywords; unknown names are a TypeError naming them, bad values a ValueError.
        ``preset`` names a set of defaults (:data:`PRESETS`: "accurate", the default, or "thesis",
        the tolerances that reproduce the thesis' iteration counts); keywords override it. Without
        keywords, :data:`DEFAULT_OPTIONS` (frozen, so it can be shared)."""
        if not options:
            return DEFAULT_OPTIONS
        preset = options.pop("preset", "accurate")
        if preset not in PRESETS:
            raise InvalidValueError(f"preset: expected one of {sorted(PRESETS)}, got {preset!r}")
        options = {**PRESETS[preset], **options}
        if not options:
            return DEFAULT_OPTIONS
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(options) - names)
        if unknown:
            raise UnknownOptionError(f"EPA: unknown option(s) {unknown}; known: {sorted(names)}")
        opts = cls(**options)
        opts._check()
        return opts

    def _check(self) -> None:
        for name in ("max_iter", "newton_steps", "progress_window", "gp_max_iter"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or value < 1:
                raise InvalidValueError(f"{name}: expected a positive integer, got {value!r}")
        for name in ("grad_tol", "progress_tol", "kappa_max", "alpha_init", "f_offset", "hot_alpha_factor",
                     "hot_alpha_min", "feas_tol", "gp_tol", "gp_shift", "rank_tol", "violation_tol", "equal_sv_tol"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise InvalidValueError(f"{name}: expected a finite positive number, got {value!r}")
        if not 0 < self.hot_shrink <= 1:
            raise InvalidValueError(f"hot_shrink: expected delta_1 in (0, 1], got {self.hot_shrink!r}")
        if self.hot_alpha_factor < 1:
            raise InvalidValueError(f"hot_alpha_factor: expected delta_2 >= 1, got {self.hot_alpha_factor!r}")
        if self.kappa_max <= 1:
            raise InvalidValueError(f"kappa_max: expected a number > 1, got {self.kappa_max!r}")

    def pack(self) -> tuple[np.ndarray, np.ndarray]:
        """(integer, float) parameter arrays for the slots I_MAX_ITER ... I_GP_MAX_ITER of iopt and
        F_GRAD_TOL ... F_EQUAL_SV_TOL of fopt (INT_OPTIONS, FLOAT_OPTIONS)."""
        ints = np.array([getattr(self, name) for name in INT_OPTIONS], dtype=np.int64)
        floats = np.array([getattr(self, name) for name in FLOAT_OPTIONS], dtype=float)
        return ints, floats


#: The defaults, built and checked once (``EPAOptions.build()`` without keywords returns them).
#: Named option sets: "accurate" (the defaults) and "thesis" (the coarser minimum-progress stop of
#: 6.3.1 that reproduces the thesis' iteration counts, e.g. (6.64): 6 / 11 / 11 (2)).
PRESETS: dict[str, dict] = {"accurate": {}, "thesis": {"progress_tol": 5e-4}}
DEFAULT_OPTIONS = EPAOptions()
DEFAULT_OPTIONS._check()


def check_infeasible_mode(infeasible: str) -> str:
    """The mode, or a ValueError naming the known ones."""
    if infeasible not in INFEASIBLE_MODES:
        raise InvalidValueError(f"infeasible: expected one of {INFEASIBLE_MODES}, got {infeasible!r}")
    return infeasible


def infeasible_code(infeasible: str) -> int:
    """The core's code of an infeasibility handling: 0 projection, 1 gradient projection, 2 auto."""
    return ("projection", "gradient_projection", "auto").index(check_infeasible_mode(infeasible))
