"""The hand-tuned hot path of the QP interface, behind one boundary.

A closed loop changes one vector per step (v enters (6.2) as b_eq, (6.1) through g) and solves; at
an update + solve of ~3-15 us at n = 10, each Python call, attribute read or temporary object
costs a measurable share. What is tuned for that lives here, and only here:

* :func:`all_finite`: the finiteness test of every validated array (a byte test, see
  :func:`maybe_not_finite`), ~0.3 us instead of ~1 us for ``np.isfinite(a).all()``;
* :func:`solver_update`: ``QPSolver.update`` itself, whose closed-loop case (g or b_eq alone, a
  value that can be taken as it is) is written out; every other case goes to the validated path
  of :meth:`workbench.qp.QP.replace`;
* :func:`solved`: the Solution of a successful solve without the argument normalisation of
  ``Solution.__init__`` (~0.15 us instead of 0.3), for the adapters;
* :func:`check_pack` and :func:`relative_violation`: the post-solve check of every "solved"
  (x finite, constraint violation relative to the data), one compiled call on a packed copy of the
  constraints that closed-loop snapshots share (the numerical rule is documented in
  :data:`workbench.qp.RESIDUAL_TOL`);
* :class:`TwoSidedData` and :func:`two_sided_check`: the same check, to the last bit, on the data a
  session holds in the two-sided form ``lower <= [x; A x] <= upper`` (DAQP's), reached through one
  integer: a session that solves and checks in one call (``checked_solve``, see
  :class:`workbench.qp.QPSolver`) pays ~0.35 us per closed-loop step at (10, 5) for it (the
  A/B of `workbench run qp-overhead`; 0.54 us with vector_check).

The plain path is :mod:`workbench.qp`; tests/test_qp_fastpath.py checks that both validate and
solve alike. This module knows the slots of :class:`workbench.qp.QP` and :class:`workbench.qp.Solution`.
"""

from __future__ import annotations

import math
import sys
from typing import Any

import numba
import numpy as np
from numba.extending import intrinsic

__all__ = ["all_finite", "maybe_not_finite", "solver_update", "solved", "check_pack", "relative_violation",
           "vector_check", "TwoSidedData", "two_sided_violation", "two_sided_check", "UNCHANGED", "ONLY_G",
           "ONLY_B_EQ"]

#: The byte of a native float64 that holds its sign and the 7 high exponent bits.
_TOP_BYTE = 7 if sys.byteorder == "little" else 0
BYTE_TEST_MAX = 256  # up to this many entries the byte test beats the BLAS dot
_FLOAT64 = np.dtype(np.float64)
#: The strides of a C-contiguous 1-D float64 array (tested instead of ``.flags.c_contiguous``,
#: which builds a flags object: ~0.1 us of an update right after a solve). A 1-element array may
#: be contiguous with other strides; it then takes the validated path, harmlessly.
_UNIT_STRIDE = (8,)
_new_object = object.__new__
_NDARRAY = np.ndarray  # module globals: one lookup each on the hot path (np.ndarray is two)
#: workbench.qp's QP and Solution classes and Status.SOLVED, set by :func:`bind` when workbench.qp
#: has defined them (it imports this module first: the cycle is broken here, not by a lookup per call).
_QP: Any = None
_SOLUTION: Any = None
_SOLVED: Any = None


def bind(qp_class, solution_class, solved_status) -> None:
    """Called once by workbench.qp with the classes this module builds instances of."""
    global _QP, _SOLUTION, _SOLVED
    _QP, _SOLUTION, _SOLVED = qp_class, solution_class, solved_status


def maybe_not_finite(arr: np.ndarray) -> bool:
    """False if every entry of the float64 array ``arr`` is certainly finite; True if one may not
    be (then the caller runs the exact ``np.isfinite`` test). A NaN or inf has all 11 exponent bits
    set, so its top byte is 0x7F or 0xFF; a finite entry has that top byte only if |x| >= 2^1009
    (~5e303). Up to 256 entries the top bytes are searched in ``arr.tobytes()`` (two C copies and
    two memchr, no Python object per entry), else NaN and inf propagate into the BLAS dot
    ``arr . arr`` (which overflows to inf beyond |x| ~ 1e154: the exact test then decides).
    Measured in the qp-overhead study's closed loop (cold caches after each DAQP solve), over an
    update of 5 / 25 / 50 entries: 0.3 / 0.26 / 0.37 us, against 0.36 / 0.7 / 1.0 us for a Python
    sum of ``tolist()``, 0.7 / 0.5 / 0.85 us for the dot and ~1 us for ``np.add.reduce``."""
    if arr.size <= BYTE_TEST_MAX:
        top = arr.tobytes()[_TOP_BYTE::8]
        return 0x7F in top or 0xFF in top
    flat = arr.reshape(-1)
    return not math.isfinite(flat.dot(flat))


def all_finite(arr: np.ndarray) -> bool:
    """True if every entry of the float64 array ``arr`` is finite (the cheap test, then the exact one)."""
    return not maybe_not_finite(arr) or bool(np.isfinite(arr).all())


class _Unchanged:
    """The default of QPSolver.update's named fields: "not given" (None would be a value)."""

    __slots__ = ()

    def __repr__(self) -> str:
        return "<unchanged>"


UNCHANGED: Any = _Unchanged()
#: The ``changed`` sets of the closed loop's updates (workbench.qp.CHANGED_ONE holds these very objects).
ONLY_G, ONLY_B_EQ = frozenset(("g",)), frozenset(("b_eq",))


def solver_update(self, *, g=UNCHANGED, b_eq=UNCHANGED, **fields) -> None:
    """Change some of H, g, A_eq, b_eq, A_in, b_in, lb, ub (keywords; same shapes as before).

    The new data is validated into a new :class:`~workbench.qp.QP` (the arrays of the unchanged
    fields shared), so a Solution returned earlier keeps the data it was solved with. A float64
    array of the right shape is taken as it is (if C-contiguous), not copied: do not change it in
    place afterwards.

    (``QPSolver.update``, defined here.) The closed loop's update of g or b_eq alone, with a value
    that can be taken as it is (a C-contiguous float64 vector of the right length, certainly
    finite), is written out below: no keyword dict, no set algebra, no call but the session's
    update (each call costs ~0.07 us of a ~3 us closed-loop step). Anything else, and any value
    that needs converting or a diagnosis, goes through ``self._update_fields``, the validated path
    of :meth:`workbench.qp.QP.replace`."""
    if fields or (g is UNCHANGED) is (b_eq is UNCHANGED):
        self._update_fields(g, b_eq, fields)
        return
    qp = self.qp
    if b_eq is UNCHANGED:
        value, size = g, qp.n
    else:
        value, size = b_eq, self._n_eq
    if not (type(value) is _NDARRAY and value.dtype is _FLOAT64 and value.strides == _UNIT_STRIDE
            and len(value) == size):
        self._update_fields(g, b_eq, fields)
        return
    if size <= BYTE_TEST_MAX:  # maybe_not_finite, written out
        top = value.tobytes()[_TOP_BYTE::8]
        if 0x7F in top or 0xFF in top:
            self._update_fields(g, b_eq, fields)
            return
    elif maybe_not_finite(value):
        self._update_fields(g, b_eq, fields)
        return
    new = _new_object(_QP)  # a snapshot sharing every other array
    if b_eq is UNCHANGED:
        new.g = value
        new.b_eq = qp.b_eq
        changed = ONLY_G
    else:
        new.g = qp.g
        new.b_eq = value
        changed = ONLY_B_EQ
    new.n = qp.n
    new._rest = qp._rest
    self._session_update(new, changed)
    self.qp = new


def solved(x, iterations: int, solve_time: float, solver: str, raw, qp):
    """``Solution(x, "solved", iterations, solve_time, 0.0, solver, raw, qp=qp)`` without the
    argument normalisation of ``__init__``; ``iterations`` must be an int."""
    sol = _new_object(_SOLUTION)
    # one store per statement: a multiple assignment of more than three builds and unpacks a tuple
    sol.x = x
    sol.status = _SOLVED
    sol.iterations = iterations
    sol.solve_time = solve_time
    sol.setup_time = 0.0
    sol.solver = solver
    sol.raw = raw
    sol._info = sol._objective = sol._residual = None
    sol._qp = qp
    return sol


def check_pack(qp) -> np.ndarray:
    """The constraints of ``qp`` other than b_eq in one float64 array of n + 1 columns, for
    :func:`relative_violation`: row 0 is lb (column n: the largest finite magnitude among lb, ub and
    b_in), row 1 ub, then the rows of A_eq (column n unused: b_eq changes in a closed loop and is
    passed apart), then the rows of A_in with a finite b_in (b_in in column n). Built once per
    shared part of a QP (closed-loop snapshots share it)."""
    n, ne = qp.n, qp.A_eq.shape[0]
    keep = np.isfinite(qp.b_in)
    pack = np.zeros((2 + ne + int(keep.sum()), n + 1))
    pack[0, :n], pack[1, :n] = qp.lb, qp.ub
    pack[2:2 + ne, :n] = qp.A_eq
    pack[2 + ne:, :n], pack[2 + ne:, n] = qp.A_in[keep], qp.b_in[keep]
    finite = [a[np.isfinite(a)] for a in (qp.lb, qp.ub, qp.b_in)]
    pack[0, n] = max((float(np.abs(a).max()) for a in finite if a.size), default=0.0)
    return pack


def vector_check():
    """The compiled :func:`relative_violation` for float64 arrays (a C-contiguous 2-D pack and 1-D
    b_eq, a 1-D x of any strides) as a plain builtin, called without numba's dispatcher: the dispatcher resolves the
    types of the three arrays on every call, ~0.1 us of the ~0.6 us that the check of a solved x
    added to a closed-loop step at (10, 5). It does not check its arguments (another dtype, ndim or
    layout reads memory wrongly): the caller passes a pack of :func:`check_pack`, the QP's b_eq (a
    C-contiguous float64 vector by construction) and an x it has tested to be a 1-D float64
    ndarray (``x.ndim`` reads a cached int, ``x.strides`` would build a tuple). Compiles
    relative_violation for that signature if needed."""
    signature = (_C_MATRIX, _C_VECTOR, _ANY_VECTOR)
    if signature not in relative_violation.overloads:
        relative_violation.compile(signature)
    return relative_violation.overloads[signature].entry_point


_C_MATRIX = numba.types.Array(numba.types.float64, 2, "C")
_C_VECTOR = numba.types.Array(numba.types.float64, 1, "C")
_ANY_VECTOR = numba.types.Array(numba.types.float64, 1, "A")


@numba.njit(cache=True, error_model="numpy")
def relative_violation(pack, b_eq, x):  # pragma: no cover - compiled (tested through QPSolver / solve_qp)
    """The largest constraint violation at ``x`` (equalities, inequalities, bounds) divided by the
    data's scale ``max(|b_eq|, |b_in|, |lb|, |ub| (finite ones), max_i sum_j |a_ij x_j|, 1e-300)``;
    inf if x has not n entries or one is not finite. ``pack`` is :func:`check_pack` of the QP. One
    compiled call with three arrays (~0.35 us at n = 10 against ~1 us for the same test in NumPy
    calls; each array argument costs ~0.05 us of numba's dispatch)."""
    n = pack.shape[1] - 1
    ne = b_eq.shape[0]
    if x.shape[0] != n:
        return np.inf
    scale = pack[0, n]
    worst = 0.0
    for j in range(n):
        xj = x[j]
        if not abs(xj) <= 1.7976931348623157e308:  # NaN or inf
            return np.inf
        worst = max(worst, pack[0, j] - xj, xj - pack[1, j])
    for i in range(ne):
        s = 0.0
        a = 0.0
        row = 2 + i
        for j in range(n):
            t = pack[row, j] * x[j]
            s += t
            a += abs(t)
        scale = max(scale, abs(b_eq[i]), a)
        worst = max(worst, abs(s - b_eq[i]))
    for row in range(2 + ne, pack.shape[0]):
        s = 0.0
        a = 0.0
        for j in range(n):
            t = pack[row, j] * x[j]
            s += t
            a += abs(t)
        scale = max(scale, a)
        worst = max(worst, s - pack[row, n])
    return worst / max(scale, 1e-300)


_MAX_FLOAT = 1.7976931348623157e308  # the largest finite float64: |v| <= it is False for NaN and inf


class TwoSidedData:
    """The constraints of a QP in the two-sided form ``lower <= [x; A x] <= upper`` (the first n
    entries of lower / upper are the simple bounds, then one per row of A; an equality has
    lower = upper, a one-sided row an infinite side, a row with both sides infinite is no
    constraint), in one float64 buffer that a session writes its data into and keeps for its life:
    ``buffer = [n, rows, A (rows x n, C order), upper (n + rows), lower (n + rows)]``.

    A session whose solver takes this form (DAQP's ``A``, ``bupper``, ``blower``) builds its arrays
    as the views :attr:`A`, :attr:`upper` and :attr:`lower`, so that the check of its solved x reads
    the data the solver was given, updated in place by the session's own writes, through one
    integer (:attr:`address`) instead of three array arguments (see :func:`two_sided_check`)."""

    __slots__ = ("buffer", "A", "upper", "lower", "address")

    def __init__(self, n: int, rows: int) -> None:
        head = 2
        self.buffer = np.zeros(head + rows * n + 2 * (n + rows))
        self.buffer[0], self.buffer[1] = n, rows
        start = head + rows * n
        self.A = self.buffer[head:start].reshape(rows, n)
        self.upper = self.buffer[start:start + n + rows]
        self.lower = self.buffer[start + n + rows:]
        self.address = self.buffer.ctypes.data


@intrinsic
def _float64_pointer(typingctx, address):  # pragma: no cover - compiled
    """The float64 pointer held in the integer ``address``."""
    if not isinstance(address, numba.types.Integer):
        return None
    signature = numba.types.CPointer(numba.types.float64)(address)

    def codegen(context, builder, sig, args):
        return builder.inttoptr(args[0], context.get_value_type(sig.return_type))

    return signature, codegen


@numba.njit(cache=True, error_model="numpy")
def two_sided_violation(buffer, x):  # pragma: no cover - compiled (tested through QPSolver)
    """:func:`relative_violation` of ``x`` for the constraints in a :class:`TwoSidedData` buffer:
    the largest violation ``max(lower - [x; A x], [x; A x] - upper)`` divided by the scale
    ``max(|lower|, |upper| (finite ones), sum_j |a_ij x_j| over the rows with a finite side,
    1e-300)``; inf if x has not n entries or one is not finite.
    For the same QP this is the value of relative_violation, to the last bit (the same sums in the
    same order, the maxima of the same numbers)."""
    n = int(buffer[0])
    rows = int(buffer[1])
    if x.shape[0] != n:
        return np.inf
    upper = 2 + rows * n  # where upper starts in the buffer; lower follows it
    lower = upper + n + rows
    scale = 0.0
    worst = 0.0
    for j in range(n):
        xj = x[j]
        if not abs(xj) <= _MAX_FLOAT:  # NaN or inf
            return np.inf
        u = buffer[upper + j]
        lo = buffer[lower + j]
        worst = max(worst, lo - xj, xj - u)
        if abs(u) <= _MAX_FLOAT:
            scale = max(scale, abs(u))
        if abs(lo) <= _MAX_FLOAT:
            scale = max(scale, abs(lo))
    for i in range(rows):
        u = buffer[upper + n + i]
        lo = buffer[lower + n + i]
        finite_u = abs(u) <= _MAX_FLOAT
        finite_lo = abs(lo) <= _MAX_FLOAT
        if not (finite_u or finite_lo):
            continue  # both sides infinite: no constraint
        s = 0.0
        a = 0.0
        row = 2 + i * n
        for j in range(n):
            t = buffer[row + j] * x[j]
            s += t
            a += abs(t)
        scale = max(scale, a)
        if finite_u:
            scale = max(scale, abs(u))
        if finite_lo:
            scale = max(scale, abs(lo))
        worst = max(worst, s - u, lo - s)
    return worst / max(scale, 1e-300)


@numba.njit(cache=True, error_model="numpy")
def _two_sided_at(address, x):  # pragma: no cover - compiled
    """:func:`two_sided_violation` of the :class:`TwoSidedData` buffer at ``address``."""
    head = numba.carray(_float64_pointer(address), 2)
    n, rows = int(head[0]), int(head[1])
    return two_sided_violation(numba.carray(_float64_pointer(address), 2 + rows * n + 2 * (n + rows)), x)


def two_sided_check():
    """The compiled check of a session's solved x against its :class:`TwoSidedData`, as a plain
    builtin ``check(address, x)`` (no numba dispatcher) returning :func:`two_sided_violation`: the
    closed loop's check at (10, 5) with one array argument and one integer instead of
    :func:`vector_check`'s three arrays (numba makes a reference record per array argument, ~0.1 us
    each). Unchecked arguments: ``address`` must be the :attr:`TwoSidedData.address` of data kept
    alive, x a 1-D float64 ndarray (any strides); the session that calls it guarantees both.
    Compiles the function if needed (numba caches it on disk)."""
    signature = (numba.types.intp, _ANY_VECTOR)
    if signature not in _two_sided_at.overloads:
        _two_sided_at.compile(signature)
    return _two_sided_at.overloads[signature].entry_point
