"""The transformation system and its integration: numba kernels shared by `DMP` and `CartesianDMP`.

Linear channels (Pastor, Hoffmann, Asfour, Schaal 2009, Eq. 1, with the gate of canonical.py):

    tau v' = K (g - x) - D v - K (g - x0) gate(s) + K f(s),    tau x' = v

Orientation (Ude et al. 2014, Eq. 17-18, with the same start term and gate so that it behaves like the linear
channels: no jump at t = 0, the plain spring-damper after tau):

    tau eta' = K 2 log(g * conj(q)) - D eta - K 2 log(g * conj(q0)) gate(s) + K f_o(s),
    tau q'   = 1/2 eta * q                      (eta = tau omega, omega the world-frame angular velocity)

Phase stopping (canonical.py) stretches tau by the factor slow_down >= 1 in both the canonical and the
transformation system for the step, so a lagging arm makes the DMP wait *on its path*.

One call integrates one dt from the state in `state`: classical RK4 on (x, v), with the phase solved exactly
over the step (canonical.phase_after); for the orientation the same four stages with each stage's quaternion
reached through the exponential map from q (a Runge-Kutta-Munthe-Kaas scheme without the commutator
correction: second order in the rotation, always on the unit sphere). A dt longer than MAX_SUBSTEP * tau is
split into equal substeps, so results do not depend on the caller's sampling rate.

Array layouts (float64, built by primitive.py):
    state  = [t, s, x (n_lin), v (n_lin), q (4, if orientation), eta (3, if orientation)]
    params = [K, D, tau, phase_stop_gain, goal x (n_lin), start x0 (n_lin), goal q (4), start q0 (4)]
External columns put the orientation at `quat_col` (-1: none): positions x..., qx qy qz qw, x...; velocities
x'..., wx wy wz, x'... (linear channels in order around it).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from learning.dmp import canonical, quaternion
from learning.dmp.forcing import evaluate_into

#: The longest internal integration step, as a fraction of tau (200 steps per tau at least).
MAX_SUBSTEP = 0.005

P_K, P_D, P_TAU, P_GAIN, P_VECTORS = 0, 1, 2, 3, 4
S_TIME, S_PHASE, S_VECTORS = 0, 1, 2

#: Error codes of `step`.
OK, MEASURED_NOT_FINITE, MEASURED_NOT_UNIT = 0, 1, 2


@njit(cache=True)
def _advance(state, params, weights, centres, widths, h, slow_down, n_lin, has_quat, work):
    """One RK4 step of length h (see the module docstring); slow_down >= 1 stretches tau (phase stopping).

    work (4, n_forcing): the forcing term at s0, s_half and s1, and in work[3, 0] the phase of the last row (NaN:
    none): a step that starts where the previous one ended reuses its f(s1), a third of the evaluations."""
    K = params[P_K]
    D = params[P_D]
    tau = params[P_TAU] * slow_down
    s0 = state[S_PHASE]
    s_half = canonical.phase_after(s0, 0.5 * h, tau)
    s1 = canonical.phase_after(s0, h, tau)
    f0 = work[0]
    fh = work[1]
    f1 = work[2]
    if work[3, 0] == s0:
        f0[:] = f1
    else:
        evaluate_into(s0, weights, centres, widths, f0)
    evaluate_into(s_half, weights, centres, widths, fh)
    evaluate_into(s1, weights, centres, widths, f1)
    work[3, 0] = s1
    xi0 = canonical.gate(s0)
    xih = canonical.gate(s_half)
    xi1 = canonical.gate(s1)
    ih = 0.5 * h
    for j in range(n_lin):
        g = params[P_VECTORS + j]
        x0 = params[P_VECTORS + n_lin + j]
        x = state[S_VECTORS + j]
        v = state[S_VECTORS + n_lin + j]
        k1x = v / tau
        k1v = (K * (g - x) - D * v - K * (g - x0) * xi0 + K * f0[j]) / tau
        x2 = x + ih * k1x
        v2 = v + ih * k1v
        k2x = v2 / tau
        k2v = (K * (g - x2) - D * v2 - K * (g - x0) * xih + K * fh[j]) / tau
        x3 = x + ih * k2x
        v3 = v + ih * k2v
        k3x = v3 / tau
        k3v = (K * (g - x3) - D * v3 - K * (g - x0) * xih + K * fh[j]) / tau
        x4 = x + h * k3x
        v4 = v + h * k3v
        k4x = v4 / tau
        k4v = (K * (g - x4) - D * v4 - K * (g - x0) * xi1 + K * f1[j]) / tau
        state[S_VECTORS + j] = x + h / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
        state[S_VECTORS + n_lin + j] = v + h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
    if has_quat:
        qi = S_VECTORS + 2 * n_lin
        ei = qi + 4
        gi = P_VECTORS + 2 * n_lin
        q = (state[qi], state[qi + 1], state[qi + 2], state[qi + 3])
        goal = (params[gi], params[gi + 1], params[gi + 2], params[gi + 3])
        start = (params[gi + 4], params[gi + 5], params[gi + 6], params[gi + 7])
        e0 = quaternion.rotation_vector_between(goal, start)
        eta = (state[ei], state[ei + 1], state[ei + 2])
        # stage 1
        er = quaternion.rotation_vector_between(goal, q)
        a1 = (
            (K * er[0] - D * eta[0] - K * e0[0] * xi0 + K * f0[n_lin]) / tau,
            (K * er[1] - D * eta[1] - K * e0[1] * xi0 + K * f0[n_lin + 1]) / tau,
            (K * er[2] - D * eta[2] - K * e0[2] * xi0 + K * f0[n_lin + 2]) / tau,
        )
        w1 = (eta[0] / tau, eta[1] / tau, eta[2] / tau)
        # stage 2
        q2 = quaternion.multiply(quaternion.exp((0.5 * ih * w1[0], 0.5 * ih * w1[1], 0.5 * ih * w1[2])), q)
        eta2 = (eta[0] + ih * a1[0], eta[1] + ih * a1[1], eta[2] + ih * a1[2])
        er = quaternion.rotation_vector_between(goal, q2)
        a2 = (
            (K * er[0] - D * eta2[0] - K * e0[0] * xih + K * fh[n_lin]) / tau,
            (K * er[1] - D * eta2[1] - K * e0[1] * xih + K * fh[n_lin + 1]) / tau,
            (K * er[2] - D * eta2[2] - K * e0[2] * xih + K * fh[n_lin + 2]) / tau,
        )
        w2 = (eta2[0] / tau, eta2[1] / tau, eta2[2] / tau)
        # stage 3
        q3 = quaternion.multiply(quaternion.exp((0.5 * ih * w2[0], 0.5 * ih * w2[1], 0.5 * ih * w2[2])), q)
        eta3 = (eta[0] + ih * a2[0], eta[1] + ih * a2[1], eta[2] + ih * a2[2])
        er = quaternion.rotation_vector_between(goal, q3)
        a3 = (
            (K * er[0] - D * eta3[0] - K * e0[0] * xih + K * fh[n_lin]) / tau,
            (K * er[1] - D * eta3[1] - K * e0[1] * xih + K * fh[n_lin + 1]) / tau,
            (K * er[2] - D * eta3[2] - K * e0[2] * xih + K * fh[n_lin + 2]) / tau,
        )
        w3 = (eta3[0] / tau, eta3[1] / tau, eta3[2] / tau)
        # stage 4
        q4 = quaternion.multiply(quaternion.exp((0.5 * h * w3[0], 0.5 * h * w3[1], 0.5 * h * w3[2])), q)
        eta4 = (eta[0] + h * a3[0], eta[1] + h * a3[1], eta[2] + h * a3[2])
        er = quaternion.rotation_vector_between(goal, q4)
        a4 = (
            (K * er[0] - D * eta4[0] - K * e0[0] * xi1 + K * f1[n_lin]) / tau,
            (K * er[1] - D * eta4[1] - K * e0[1] * xi1 + K * f1[n_lin + 1]) / tau,
            (K * er[2] - D * eta4[2] - K * e0[2] * xi1 + K * f1[n_lin + 2]) / tau,
        )
        w4 = (eta4[0] / tau, eta4[1] / tau, eta4[2] / tau)
        c = h / 6.0
        turn = (
            0.5 * c * (w1[0] + 2.0 * w2[0] + 2.0 * w3[0] + w4[0]),
            0.5 * c * (w1[1] + 2.0 * w2[1] + 2.0 * w3[1] + w4[1]),
            0.5 * c * (w1[2] + 2.0 * w2[2] + 2.0 * w3[2] + w4[2]),
        )
        qn = quaternion.multiply(quaternion.exp(turn), q)
        norm = math.sqrt(qn[0] * qn[0] + qn[1] * qn[1] + qn[2] * qn[2] + qn[3] * qn[3])
        for k in range(4):
            state[qi + k] = qn[k] / norm
        for k in range(3):
            state[ei + k] = eta[k] + c * (a1[k] + 2.0 * a2[k] + 2.0 * a3[k] + a4[k])
    state[S_PHASE] = s1


@njit(cache=True)
def _work(n_forcing):
    """_advance's scratch rows, with no forcing term evaluated yet."""
    work = np.empty((4, n_forcing))
    work[3, 0] = np.nan
    return work


@njit(cache=True)
def _integrate(state, params, weights, centres, widths, dt, slow_down, n_lin, has_quat, work):
    """Advance the state by dt (substeps of at most MAX_SUBSTEP * tau)."""
    n_sub = int(math.ceil(dt / (MAX_SUBSTEP * params[P_TAU])))
    if n_sub < 1:
        n_sub = 1
    h = dt / n_sub
    for _ in range(n_sub):
        _advance(state, params, weights, centres, widths, h, slow_down, n_lin, has_quat, work)
    state[S_TIME] += dt


@njit(cache=True)
def _write_position(state, n_lin, quat_col, out):
    if quat_col < 0:
        for j in range(n_lin):
            out[j] = state[S_VECTORS + j]
        return
    qi = S_VECTORS + 2 * n_lin
    for c in range(out.shape[0]):
        if c < quat_col:
            out[c] = state[S_VECTORS + c]
        elif c < quat_col + 4:
            out[c] = state[qi + c - quat_col]
        else:
            out[c] = state[S_VECTORS + c - 4]


@njit(cache=True)
def _write_velocity(state, tau, n_lin, quat_col, out):
    """Velocities x' = v / tau and omega = eta / tau, with tau the effective (phase-stopped) one."""
    vi = S_VECTORS + n_lin
    if quat_col < 0:
        for j in range(n_lin):
            out[j] = state[vi + j] / tau
        return
    ei = S_VECTORS + 2 * n_lin + 4
    for c in range(out.shape[0]):
        if c < quat_col:
            out[c] = state[vi + c] / tau
        elif c < quat_col + 3:
            out[c] = state[ei + c - quat_col] / tau
        else:
            out[c] = state[vi + c - 3] / tau


@njit(cache=True)
def step(state, params, weights, centres, widths, dt, measured, has_measured, quat_col, y_out, yd_out):
    """Closed-loop step: integrate one dt from `state` (in place), slowing the phase by the error between
    `measured` (external position columns) and the DMP's own position; write position and velocity.

    Returns OK, or MEASURED_NOT_FINITE / MEASURED_NOT_UNIT (state untouched) for the caller to raise."""
    has_quat = quat_col >= 0
    n_lin = weights.shape[0] - 3 if has_quat else weights.shape[0]
    slow_down = 1.0
    if has_measured:
        err2 = 0.0
        for c in range(measured.shape[0]):
            if not math.isfinite(measured[c]):
                return MEASURED_NOT_FINITE
        for c in range(measured.shape[0]):
            if has_quat and quat_col <= c < quat_col + 4:
                continue
            j = c if (not has_quat or c < quat_col) else c - 4
            d = measured[c] - state[S_VECTORS + j]
            err2 += d * d
        if has_quat:
            m = (measured[quat_col], measured[quat_col + 1], measured[quat_col + 2], measured[quat_col + 3])
            norm = math.sqrt(m[0] * m[0] + m[1] * m[1] + m[2] * m[2] + m[3] * m[3])
            if abs(norm - 1.0) > quaternion.UNIT_NORM_TOLERANCE:
                return MEASURED_NOT_UNIT
            qi = S_VECTORS + 2 * n_lin
            q = (state[qi], state[qi + 1], state[qi + 2], state[qi + 3])
            r = quaternion.rotation_vector_between((m[0] / norm, m[1] / norm, m[2] / norm, m[3] / norm), q)
            err2 += r[0] * r[0] + r[1] * r[1] + r[2] * r[2]
        slow_down = 1.0 + params[P_GAIN] * err2
    work = _work(weights.shape[0])
    _integrate(state, params, weights, centres, widths, dt, slow_down, n_lin, has_quat, work)
    _write_position(state, n_lin, quat_col, y_out)
    _write_velocity(state, params[P_TAU] * slow_down, n_lin, quat_col, yd_out)
    return OK


@njit(cache=True)
def rollout(t, state, params, weights, centres, widths, quat_col, Y_out):
    """Open-loop rollout on the time grid t (Y_out[k] at t[k], Y_out[0] the start); advances `state`."""
    has_quat = quat_col >= 0
    n_lin = weights.shape[0] - 3 if has_quat else weights.shape[0]
    work = _work(weights.shape[0])
    _write_position(state, n_lin, quat_col, Y_out[0])
    for k in range(1, t.shape[0]):
        _integrate(state, params, weights, centres, widths, t[k] - t[k - 1], 1.0, n_lin, has_quat, work)
        _write_position(state, n_lin, quat_col, Y_out[k])
