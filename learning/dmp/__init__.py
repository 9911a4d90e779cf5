"""Dynamic movement primitives: learn a motion from demonstrations, replay it from any start to any goal at any
speed, open loop (`rollout`) or closed loop at the control rate (`reset` / `step`, with phase stopping).

    from learning.dmp import DMP, CartesianDMP

DMP: Pastor et al. (2009), any number of dimensions on one phase. CartesianDMP: position + unit quaternion
(Ude et al. 2014, scalar-last x y z w) + extra channels on the same phase. See docs/dmp.md for the
contract.
"""

from learning.dmp.cartesian import CartesianDMP
from learning.dmp.dmp import DMP
from learning.dmp.primitive import FitResidual, NotFittedError

__all__ = ["CartesianDMP", "DMP", "FitResidual", "NotFittedError"]
