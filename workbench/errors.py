"""The package's exception classes; each also derives from the matching builtin."""


class WorkbenchError(Exception):
    """Base class of every error the workbench raises on purpose."""


class DimensionError(WorkbenchError, ValueError):
    """An array has the wrong shape or size."""


class NonFiniteError(WorkbenchError, ValueError):
    """An array holds NaN or inf where finite values are required."""


class BoundsError(WorkbenchError, ValueError):
    """Lower bounds exceed upper bounds."""


class NotConvexError(WorkbenchError, ValueError):
    """A matrix that must be symmetric positive (semi)definite is not."""


class RankError(WorkbenchError, ValueError):
    """A matrix has lower rank than a method needs."""


class UnknownNameError(WorkbenchError, KeyError):
    """A solver, method, study, model or parameter name is not known."""

    def __str__(self) -> str:  # KeyError quotes its message; we want it plain
        return str(self.args[0]) if self.args else ""


class SolverUnavailableError(WorkbenchError, RuntimeError):
    """A registered backend cannot be used here (its library is missing or failed to load)."""


class UnknownOptionError(WorkbenchError, TypeError):
    """A keyword option is not accepted."""


class InvalidValueError(WorkbenchError, ValueError):
    """An argument or configuration value is outside what is accepted (a non-positive tolerance,
    an unknown mode, an inconsistent combination)."""


class ArgumentTypeError(WorkbenchError, TypeError):
    """An argument has the wrong type (not a QP, not an AllocationProblem, not a Model, ...)."""
