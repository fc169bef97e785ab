"""Allocation algorithms of the thesis (chapters 2-7) behind one calling convention.

    from solvers import allocate, make_allocator, ALLOCATORS
    res = allocate(prob, v, method="wpinv")          # -> workbench.allocation.AllocationResult
    alloc = make_allocator("epa", prob, hot_start=True)
    res = alloc(v, B=None, umin=None, umax=None)     # stateful: hot start, changing B / bounds

Each method is a plain function ``fn(prob, v, **options) -> AllocationResult`` in its module; the
stateful ones (EPA, WLS with hot start, dynamic allocation) also have a class whose instances are
called as ``alloc(v, B=None, umin=None, umax=None)``. Methods are registered as entry points (groups
``workbench.allocators`` and ``workbench.stateful_allocators`` in pyproject.toml), the mechanism of the
QP backends; their modules are imported on first use, so a missing optional dependency of one method
does not break the others.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from importlib.metadata import entry_points

import numpy as np

from workbench.allocation import AllocationProblem, AllocationResult
from workbench.errors import ArgumentTypeError, UnknownNameError

__all__ = ["ALLOCATORS", "STATEFUL", "allocate", "make_allocator", "StatelessAllocator"]

#: The entry-point groups of the two forms (declared in pyproject.toml; a third-party package adds a
#: method by declaring its own entry points in them, as it adds a QP solver to ``workbench.qp_solvers``).
ONE_SHOT_GROUP = "workbench.allocators"
STATEFUL_GROUP = "workbench.stateful_allocators"


def _registered(group: str) -> dict[str, str]:
    """method name -> "module:attribute" of the entry points in ``group``, in their declaration order."""
    return {ep.name: ep.value for ep in entry_points(group=group)}


#: method name -> "module:function" of the one-shot form fn(prob, v, **options).
ALLOCATORS: dict[str, str] = _registered(ONE_SHOT_GROUP)

#: method name -> "module:Class" of the stateful form Class(prob, **options)(v, B=, umin=, umax=).
STATEFUL: dict[str, str] = _registered(STATEFUL_GROUP)


def _resolve(target: str) -> Callable:
    module, _, name = target.partition(":")
    return getattr(importlib.import_module(module), name)


def _method(method: str) -> Callable:
    try:
        target = ALLOCATORS[method]
    except KeyError:
        known = ", ".join(sorted(ALLOCATORS))
        raise UnknownNameError(f"unknown allocation method {method!r}; known: {known}") from None
    return _resolve(target)


def allocate(prob: AllocationProblem, v, method: str = "wls", **options) -> AllocationResult:
    """Allocate the virtual control v with the named method (see ``ALLOCATORS``)."""
    if not isinstance(prob, AllocationProblem):
        raise ArgumentTypeError(f"prob: expected a workbench.allocation.AllocationProblem, got {type(prob).__name__}")
    return _method(method)(prob, v, **options)


class StatelessAllocator:
    """Stateful-call wrapper of a one-shot method: alloc(v, B=None, umin=None, umax=None)."""

    def __init__(self, method: str, prob: AllocationProblem, **options) -> None:
        self.method, self.prob, self.options = method, prob, options
        self._fn = _method(method)

    def __call__(self, v, B=None, umin=None, umax=None) -> AllocationResult:
        if B is not None or umin is not None or umax is not None:
            self.prob = self.prob.with_data(B=B, umin=umin, umax=umax)
        return self._fn(self.prob, np.asarray(v, dtype=float), **self.options)


def make_allocator(method: str, prob: AllocationProblem, **options):
    """A callable allocator ``alloc(v, B=None, umin=None, umax=None)`` keeping state between calls
    where the method has any (hot start, dynamic allocation's previous u)."""
    if method in STATEFUL:
        return _resolve(STATEFUL[method])(prob, **options)
    _method(method)  # fail early on an unknown name
    return StatelessAllocator(method, prob, **options)
