"""The robustness corpus: its ground truth against brute force and closed forms, and its determinism."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from problems.qp_corpus import (
    ALLOCATION_CLASSES,
    QP_CLASSES,
    QP_INFEASIBLE_CLASSES,
    allocation_item,
    allocation_items,
    malformed_cases,
    qp_item,
    qp_items,
    qp_sequence,
    safe_norm,
)


def _rows(item):
    """Every constraint as (a, b, is_equality): a'x = b or a'x <= b (bounds included)."""
    rows = [(a, b, True) for a, b in zip(item.A_eq, item.b_eq)]
    rows += [(a, b, False) for a, b in zip(item.A_in, item.b_in)]
    eye = np.eye(item.n)
    if item.lb is not None:
        rows += [(-eye[i], -item.lb[i], False) for i in range(item.n)]
    if item.ub is not None:
        rows += [(eye[i], item.ub[i], False) for i in range(item.n)]
    return rows


def brute_force_qp(item, tol=1e-7, scale=1.0):
    """The optimum of a tiny convex QP by enumeration of active sets: each candidate solves the KKT
    system with its rows as equalities and is kept when
    it satisfies those rows and every constraint. Returns (objective, x) or (None, None) if no
    candidate is feasible. Tolerances: ``tol`` relative to each active row's magnitude, and ``tol
    scale`` for the violation of every constraint."""
    rows = _rows(item)
    equalities = [r for r in rows if r[2]]
    inequalities = [r for r in rows if not r[2]]
    best = (None, None)
    for chosen in itertools.product((False, True), repeat=len(inequalities)):
        active = equalities + [r for r, on in zip(inequalities, chosen) if on]
        n, p = item.n, len(active)
        A = np.array([a for a, _, _ in active]).reshape(p, n)
        b = np.array([b for _, b, _ in active])
        K = np.block([[item.H, A.T], [A, np.zeros((p, p))]])
        rhs = np.concatenate([-item.g, b])
        try:  # exact where K is regular (badly scaled K defeats lstsq's rank cut-off)
            sol = np.linalg.solve(K, rhs)
        except np.linalg.LinAlgError:  # dependent active rows: the subsets without them cover it
            sol = np.linalg.lstsq(K, rhs, rcond=None)[0]
        x = sol[:n]
        if p and np.any(np.abs(A @ x - b) > tol * np.maximum(np.abs(b), np.abs(A) @ np.abs(x))):
            continue
        if item.violation(x) > tol * scale:
            continue
        f = item.objective(x)
        if best[0] is None or f < best[0]:
            best = (f, x)
    return best


BRUTE_FORCE_CLASSES = ("identity", "diagonal", "box_without_zero", "zero_width_box", "duplicate_rows",
                       "redundant_rows", "box_only", "unconstrained", "badly_scaled", "badly_scaled_box_only")


@pytest.mark.parametrize("cls", BRUTE_FORCE_CLASSES)
def test_qp_optimum_agrees_with_brute_force(cls):
    checked = 0
    for index in range(40):
        item = qp_item(3, index, classes=(cls,), max_n=3)
        if len(_rows(item)) - len(item.b_eq) > 11:  # keep the enumeration small
            continue
        assert item.truth["feasible"] and item.truth["certain"], item.id
        f, x = brute_force_qp(item, scale=item.truth["constraint_scale"])
        assert f is not None, item.id
        scale = max(item.truth["objective_scale"], 1e-12)
        assert abs(item.truth["objective"] - f) <= 1e-6 * scale, (item.id, item.truth["objective"], f)
        checked += 1
        if checked == 4:
            break
    assert checked >= 2


def test_box_only_diagonal_optimum_is_the_clipped_unconstrained_minimiser():
    seen = 0
    for index in range(30):
        item = qp_item(1, index, classes=("box_only",), max_n=8)
        if np.count_nonzero(item.H - np.diag(np.diag(item.H))):
            continue
        expected = np.clip(-item.g / np.diag(item.H), item.lb, item.ub)
        np.testing.assert_allclose(item.truth["x"], expected, rtol=1e-12, atol=1e-12)
        seen += 1
    assert seen >= 3


def test_dense_box_only_reference_matches_brute_force():
    """Clarabel's reference (dense H, so no closed form) against the enumeration."""
    checked = 0
    for index in range(30):
        item = qp_item(5, index, classes=("box_only",), max_n=3)
        if not np.count_nonzero(item.H - np.diag(np.diag(item.H))):
            continue
        assert item.truth["method"] == "clarabel"
        f, _ = brute_force_qp(item, scale=item.truth["constraint_scale"])
        assert abs(item.truth["objective"] - f) <= 1e-7 * item.truth["objective_scale"]
        checked += 1
    assert checked >= 3


def test_unconstrained_optimum_solves_the_normal_equations():
    item = qp_item(0, 0, classes=("unconstrained",), max_n=10)
    x = np.asarray(item.truth["x"])
    np.testing.assert_allclose(item.H @ x, -item.g, atol=1e-9 * np.abs(item.g).max())
    assert item.lb is None and item.ub is None and not len(item.b_eq) and not len(item.b_in)


@pytest.mark.parametrize("cls", QP_INFEASIBLE_CLASSES)
def test_infeasible_classes_are_infeasible(cls):
    for index in range(3):
        item = qp_item(2, index, classes=(cls,), max_n=12)
        assert item.truth["feasible"] is False and item.truth["certain"], (item.id, item.truth["votes"])
        # and the enumeration finds no feasible vertex either (tiny sizes only)
    tiny = qp_item(2, 0, classes=(cls,), max_n=2)
    if len(_rows(tiny)) - len(tiny.b_eq) <= 11:
        data_scale = max(float(np.abs(tiny.b_in).max(initial=1.0)), float(np.abs(tiny.b_eq).max(initial=1.0)))
        assert brute_force_qp(tiny, scale=data_scale) == (None, None)


def test_mpc_like_class_has_the_public_set_shape():
    item = qp_item(0, 0, classes=("mpc_like",))
    assert item.n == 16 and item.A_in.shape == (32, 16)
    assert np.linalg.eigvalsh(item.H).min() == pytest.approx(1e-3, rel=1e-6)
    assert item.truth["feasible"] and item.truth["certain"]


def test_degenerate_classes_have_their_defect():
    zero = qp_item(0, 0, classes=("zero_width_box",), max_n=12)
    assert np.any(zero.lb == zero.ub)
    dup = qp_item(0, 0, classes=("duplicate_rows",), max_n=12)
    assert len(np.unique(dup.A_in, axis=0)) < len(dup.A_in) and len(np.unique(dup.A_eq, axis=0)) < len(dup.A_eq)
    red = qp_item(0, 0, classes=("redundant_rows",), max_n=12)
    assert np.linalg.matrix_rank(red.A_eq) < len(red.A_eq)
    shifted = qp_item(0, 0, classes=("box_without_zero",), max_n=12)
    assert np.any((shifted.lb > 0) | (shifted.ub < 0))
    scaled = qp_item(0, 0, classes=("badly_scaled",), max_n=12)
    assert np.abs(scaled.H).max() / np.abs(scaled.H[np.nonzero(scaled.H)]).min() > 1e3


def test_qp_items_are_deterministic_and_independent_of_chunking():
    a = qp_item(7, 4, max_n=10)
    b = qp_items(7, 3, 3, max_n=10)[1]
    assert a.id == b.id == "qp-7-4" and a.cls == b.cls == QP_CLASSES[4 % len(QP_CLASSES)]
    for name in ("H", "g", "A_eq", "b_eq", "A_in", "b_in", "lb", "ub"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.truth["objective"] == b.truth["objective"]
    other = qp_item(8, 4, max_n=10, truth=False)
    assert other.n != a.n or not np.array_equal(other.g, a.g)


def test_sequences_keep_the_structure_and_have_their_own_truth():
    sequence = qp_sequence(0, 1, 4, max_n=8)
    again = qp_sequence(0, 1, 4, max_n=8)
    assert [item.id for item in sequence] == ["seq-0-1.0", "seq-0-1.1", "seq-0-1.2", "seq-0-1.3"]
    for item, same in zip(sequence, again):
        assert item.H is sequence[0].H and item.A_in is sequence[0].A_in
        np.testing.assert_array_equal(item.g, same.g)
        assert item.truth["certain"] and item.truth["feasible"] == item.designed_feasible
    assert not np.array_equal(sequence[1].g, sequence[0].g)


def test_unknown_class_is_rejected():
    with pytest.raises(ValueError, match="unknown"):
        qp_item(0, 0, classes=("no_such_class",))
    with pytest.raises(ValueError, match="unknown"):
        allocation_item(0, 0, classes=("no_such_class",))


# --- allocation -----------------------------------------------------------------------------------


def _interval(item):
    """The attainable set of a k = 1 problem, in closed form: [sum min(b u), sum max(b u)]."""
    b = item.B[0]
    return float(np.minimum(b * item.umin, b * item.umax).sum()), float(np.maximum(b * item.umin, b * item.umax).sum())


def test_allocation_truth_matches_the_closed_form_for_one_virtual_control():
    checked = 0
    for index in range(120):
        item = allocation_item(4, index, max_k=1, max_m=4)
        if item.cls == "huge_v":
            continue
        lo, hi = _interval(item)
        v = float(item.v[0])
        distance = max(lo - v, v - hi, 0.0)
        assert item.truth["certain"], item.id
        assert item.truth["attainable"] == (distance <= 1e-9 * item.truth["scale"]), item.id
        assert item.truth["residual"] == pytest.approx(distance, abs=1e-9 * item.truth["scale"])
        checked += 1
    assert checked > 60


@pytest.mark.parametrize("cls", ALLOCATION_CLASSES)
def test_allocation_classes_have_certain_references(cls):
    for index in range(4):
        item = allocation_item(0, index, classes=(cls,), max_k=6, max_m=12)
        assert item.truth["certain"], (item.id, item.truth)
        assert item.truth["attainable"] == item.designed_attainable


def test_allocation_class_features():
    huge = allocation_item(0, 0, classes=("huge_v",))
    assert np.abs(huge.v).max() == 1e300 and huge.truth["attainable"] is False
    assert huge.truth["residual"] == pytest.approx(safe_norm(huge.v))
    shifted = allocation_item(0, 0, classes=("box_without_zero",))
    assert np.all(shifted.umin > 0) or np.all(shifted.umax < 0)
    deficient = allocation_item(0, 0, classes=("nearly_rank_deficient",))
    s = np.linalg.svd(deficient.B, compute_uv=False)
    assert s[-1] / s[0] < 1e-5
    ill = allocation_item(0, 0, classes=("ill_conditioned_wu",))
    assert np.linalg.cond(ill.Wu) > 1e5
    assert allocation_item(0, 0, classes=("unattainable",)).truth["attainable"] is False


def test_allocation_items_are_deterministic():
    a = allocation_item(3, 9)
    b = allocation_items(3, 8, 2)[1]
    np.testing.assert_array_equal(a.B, b.B)
    np.testing.assert_array_equal(a.v, b.v)
    assert a.truth == b.truth


def test_safe_norm_does_not_overflow():
    assert safe_norm(np.array([1e300, -1e300])) == pytest.approx(np.sqrt(2) * 1e300)
    assert safe_norm(np.array([3e-200, 4e-200])) == pytest.approx(5e-200)
    assert safe_norm(np.zeros(3)) == 0.0


def test_malformed_cases_cover_the_known_hostile_inputs():
    labels = {case.label for case in malformed_cases()}
    for expected in ("solve_qp(qp, 42)", "complex H", "complex v", "complex B", "B of shape (0, 3)",
                     "osqp max_iter=-5", "piqp eps_abs=-1", "proxqp eps_abs=nan", "qpoases nWSR='x'"):
        assert expected in labels
