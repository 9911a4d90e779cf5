"""CartesianDMP: a pose (position + unit-quaternion orientation) plus n_extra channels (e.g. the fingers), all
on one phase so that hand and fingers stay in step.

Position and extra channels follow Pastor et al. (2009) as `DMP`, with one addition on the position: a travel
profile, the part of its forcing term that scales with the travel goal - start (primitive.py `_fit_travel_profile`),
learned from demonstrations that travel at least TRAVEL_FLOOR_M, so that a reach learned over 40 cm replays as the
same reach over 13 cm or in another heading. The orientation follows Ude, Nemec,
Petric, Morimoto (2014), "Orientation in Cartesian space dynamic movement primitives", ICRA, Eq. 17-18, with the
goal error 2 log(g * conj(q)) (quaternion.py), the same start term and gate as the linear channels, and the
exponential-map integration of transformation.py; it has a travel profile of its own (the turn profile, file
format 4), scaled by the turn 2 log(g * conj(q0)) from demonstrations turning at least TURN_FLOOR_RAD, so that a
turn learned over 30 degrees ends on its goal at tau when replayed over 10 or 60.

Columns (scalar-last, the project's convention): x y z qx qy qz qw e0 .. e{n_extra-1}. Quaternions given as
input (Y, start, goal, y_measured) must have norm 1 within quaternion.UNIT_NORM_TOLERANCE; they are
renormalised, and Y's rows are made sign-continuous before learning (q and -q are the same orientation).
Goal errors take the shortest way, so a demonstration should stay within 180 degrees of its goal orientation.
step's yd columns: vx vy vz wx wy wz e0' .. (world-frame angular velocity in rad/s in place of q').
"""

from __future__ import annotations

from learning.dmp import arguments
from learning.dmp.primitive import MovementPrimitive

TRAVEL_FLOOR_M = 0.02   # shorter moves are the sensor's jitter and small corrections: no travel profile from them
TURN_FLOOR_RAD = 0.05   # the same for turns


class CartesianDMP(MovementPrimitive):
    """A pose DMP with n_extra extra channels; see the module docstring for the columns.

    phase_stop_gain: as for DMP, per m^2 of position error plus rad^2 of orientation error (and the extra
    channels' squared units): the default 2500 halves the speed at 2 cm or 1.15 degrees of error."""

    _kind = "CartesianDMP"
    _size_field = "n_extra"   # the constructor argument saved files record the shape with

    def __init__(self, n_basis=50, n_extra=0, K=100.0, D=20.0, *, phase_stop_gain=2500.0):
        n_extra = arguments.count(n_extra, "n_extra", 0)
        super().__init__(3 + n_extra, True, n_basis, K, D, phase_stop_gain, travel_floor=TRAVEL_FLOOR_M,
                         turn_floor=TURN_FLOOR_RAD)

    @property
    def n_extra(self) -> int:
        return self._n_lin - 3

    def _channel_names(self) -> tuple[str, ...]:
        return ("x", "y", "z", "orientation") + tuple(f"extra{j}" for j in range(self.n_extra))

    def _record(self) -> dict:
        return {"n_extra": self.n_extra, **super()._record()}
