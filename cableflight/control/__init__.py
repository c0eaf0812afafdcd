"""Control: the CasADi model of Eq. 5 and the NMPC of Eq. 14 with its solver back-ends."""

from cableflight.control.model import INPUT_NAMES, STATE_NAMES, ModelParams, hover_input, hover_state
from cableflight.control.nmpc import BACKENDS, Nmpc, NmpcResult, SolverOptions, make_nmpc

__all__ = [
    "BACKENDS",
    "INPUT_NAMES",
    "STATE_NAMES",
    "ModelParams",
    "Nmpc",
    "NmpcResult",
    "SolverOptions",
    "hover_input",
    "hover_state",
    "make_nmpc",
]
