"""DMP: any number of linear dimensions sharing one phase (Pastor, Hoffmann, Asfour, Schaal, ICRA 2009).

    tau v' = K (g - x) - D v - K (g - x0) gate(s) + K f(s),   tau x' = v,   tau s' = -alpha s

K = 100, D = 20 (critically damped, D^2 = 4K) as in the seed paper. No term divides by (g - x0): start equal to
goal is an ordinary case. The integration is in transformation.py, the forcing term and LWR in forcing.py, the
phase and its gate (forcing exactly zero from t = tau on) in canonical.py.
"""

from __future__ import annotations

from learning.dmp import arguments
from learning.dmp.primitive import MovementPrimitive


class DMP(MovementPrimitive):
    """A DMP over n_dims linear dimensions (columns of Y, start, goal, rollouts, step's y and yd).

    phase_stop_gain: how strongly a lagging measured state slows the DMP, per squared unit of the position error
    (canonical.py): tau_eff = tau (1 + gain |e|^2); the default 2500 halves the speed at 0.02 (2 cm) of error.
    0 disables phase stopping.
    """

    _kind = "DMP"
    _size_field = "n_dims"   # the constructor argument saved files record the shape with

    def __init__(self, n_dims, n_basis=50, K=100.0, D=20.0, *, phase_stop_gain=2500.0):
        n_dims = arguments.count(n_dims, "n_dims", 1)
        super().__init__(n_dims, False, n_basis, K, D, phase_stop_gain)

    @property
    def n_dims(self) -> int:
        return self._n_lin

    def _channel_names(self) -> tuple[str, ...]:
        return tuple(f"y{j}" for j in range(self._n_lin))

    def _record(self) -> dict:
        return {"n_dims": self._n_lin, **super()._record()}
