"""One leg: kinematics, servo mapping, protection envelope, motion, workspace.

    >>> from leg import LegKinematics
    >>> k = LegKinematics()            # the seed arm of the default robot description
    >>> k.forward([0.0, 0.3, 1.2]).round(2).tolist()
    [89.61, 0.0, -68.17]
"""

from .kinematics import (
    BRANCHES,
    EnvelopeRejected,
    Failure,
    IKError,
    IKResult,
    InvalidTarget,
    JointLimit,
    LegKinematics,
    LegModel,
    OutOfReach,
)

__all__ = [
    "BRANCHES",
    "EnvelopeRejected",
    "Failure",
    "IKError",
    "IKResult",
    "InvalidTarget",
    "JointLimit",
    "LegKinematics",
    "LegModel",
    "OutOfReach",
]
