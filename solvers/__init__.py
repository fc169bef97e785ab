"""Allocation algorithms of the thesis (chapters 2-7) behind one calling convention.

    from solvers import allocate, make_allocator, ALLOCATORS
    res = allocate(prob, v, method="wpinv")          # -> workbench.allocation.AllocationResult
    alloc = make_allocator("epa", prob, hot_start=True)
    res = alloc(v, B=None, umin=None, umax=None)     # stateful: hot start, changing B / bounds

Each method is a plain function ``fn(prob, v, **options) -> AllocationResult`` in its module; the
stateful ones (EPA, WLS with hot start, dynamic allocation) also have a class whose instances are
called as ``alloc(v, B=None, umin=None, umax=None)``. Modules are imported on first use, so a
missing optional dependency of one method does not break the others.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

import numpy as np

from workbench.allocation import AllocationProblem, AllocationResult
from workbench.errors import UnknownNameError

__all__ = ["ALLOCATORS", "STATEFUL", "allocate", "make_allocator", "StatelessAllocator"]

#: method name -> "module:function" of the one-shot form fn(prob, v, **options).
ALLOCATORS: dict[str, str] = {
    "ganging": "solvers.pinv:ganging",
    "wpinv": "solvers.pinv:wpinv",
    "daisy": "solvers.pinv:daisy_chain",
    "rpinv": "solvers.pinv:rpinv",
    "erpinv": "solvers.pinv:erpinv",
    "traditional": "solvers.pinv:traditional",
    "da": "solvers.direct:direct_allocation",
    "da_lp": "solvers.direct:direct_allocation_lp",
    "da_nullspace": "solvers.direct:da_nullspace",
    "ninv": "solvers.ninv:ninv_allocate",
    "tinv": "solvers.ninv:tinv_allocate",
    "wls": "solvers.wls:wls",
    "sls": "solvers.wls:sls",
    "fxp": "solvers.fxp:fxp",
    "ip": "solvers.ip:ip",
    "epa": "solvers.epa.allocator:epa_allocate",
    "dynamic": "solvers.dynamic:dynamic_allocate",
}

#: method name -> "module:Class" of the stateful form Class(prob, **options)(v, B=, umin=, umax=).
STATEFUL: dict[str, str] = {
    "epa": "solvers.epa.allocator:EPAAllocator",
    "wls": "solvers.wls:WLSAllocator",
    "dynamic": "solvers.dynamic:DynamicAllocator",
}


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
        raise TypeError(f"prob: expected a workbench.allocation.AllocationProblem, got {type(prob).__name__}")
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
