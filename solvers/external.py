"""The external QP backends under their former module name (each now lives in :mod:`solvers.qp`)."""

from solvers.qp.clarabel import ClarabelBackend
from solvers.qp.cvxpy import CvxpyBackend
from solvers.qp.daqp import DAQPBackend
from solvers.qp.osqp import OSQPBackend
from solvers.qp.piqp import PIQPBackend
from solvers.qp.proxqp import ProxQPBackend
from solvers.qp.qpoases import QPOASESBackend
from solvers.qp.quadprog import QuadprogBackend

__all__ = [
    "OSQPBackend",
    "PIQPBackend",
    "QPOASESBackend",
    "DAQPBackend",
    "ProxQPBackend",
    "QuadprogBackend",
    "ClarabelBackend",
    "CvxpyBackend",
]
