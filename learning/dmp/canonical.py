"""The canonical system: one phase s shared by every channel of a primitive (Pastor et al. 2009, Eq. 3).

    tau_eff s' = -alpha s,   s(0) = 1,   tau_eff = tau (1 + gain |y_measured - y|^2)

tau_eff is phase stopping (after Ijspeert et al. 2013, Neural Computation 25(2), Sec. 3.3, where the factor
divides the phase velocity): when the measured state lags the DMP, the phase slows down and waits for the arm.
Unlike Ijspeert et al., who slow only the phase, the same tau_eff is used by the transformation system
(transformation.py) for that step, so the whole DMP slows along its own path instead of its spring pulling
ahead to the equilibrium of the stopped phase. |y_measured - y| is the Euclidean norm over the linear channels
plus the orientation error angle (rad). Without a measurement tau_eff = tau and s(t) = exp(-alpha t / tau).

alpha is chosen so that s(tau) = 0.01, as in the seed paper and movement_primitives. That alone leaves the
forcing term at 1 % of its scale at t = tau, and every step after tau keeps pushing (the drift the reference
measured in existing libraries). So the forcing term and the start term are multiplied by a *gate* instead of
by s itself:

    gate(s) = max(0, (s - s_off) / (1 - s_off)),   s_off = s(tau) * (1 + 1e-9)

gate(1) = 1, it falls with s, and it is exactly 0 for every s <= s_off, i.e. from t = tau on (s_off sits a
relative 1e-9 above s(tau), 2e-10 tau earlier, so that the floating-point phase of a step that lands on tau
cannot leave a residue). After tau the motion is the plain spring-damper's.
"""

from __future__ import annotations

import math

from numba import njit

#: The phase at t = tau without phase stopping.
PHASE_AT_TAU = 0.01
#: alpha with s(tau) = PHASE_AT_TAU.
ALPHA = -math.log(PHASE_AT_TAU)
#: Where the gate reaches exactly zero (see the module docstring).
GATE_OFF = PHASE_AT_TAU * (1.0 + 1e-9)


@njit(cache=True, inline="always")
def gate(s):
    """The forcing-term gate: 1 at s = 1, exactly 0 from s = GATE_OFF (t = tau) on."""
    g = (s - GATE_OFF) / (1.0 - GATE_OFF)
    return g if g > 0.0 else 0.0


@njit(cache=True, inline="always")
def phase_after(s, dt, tau):
    """Exact solution of tau s' = -alpha s over dt (tau held over the step)."""
    return s * math.exp(-ALPHA * dt / tau)
