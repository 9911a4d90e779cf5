"""learning.dmp against movement_primitives 0.9.1, side by side in one run (issue 4's targets).

    .venv/bin/pip install -e '.[benchmark]'    # movement_primitives (and pytransform3d, which it imports)
    .venv/bin/python tests/benchmarks/bench_dmp.py [--repeat 20]

Prints, for both libraries on the same demonstrations (1000 samples, 50 basis functions, K = 100, D = 20, i.e.
movement_primitives' alpha_y = 20, beta_y = 5): 3-D learn, rollout and one closed-loop step; 7-D pose learn and
rollout; reproduction RMSE on a smooth 3-D demonstration; the drift after tau on a demonstration that ends while
moving. Times are the best of --repeat runs (the median in brackets): the cores may be shared, say so when
quoting them. movement_primitives orders quaternions w x y z; the conversion happens outside the timed calls.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time

import numpy as np

from learning.dmp import DMP, CartesianDMP

N, N_BASIS, K, D = 1000, 50, 100.0, 20.0


def smooth_demo():
    """A 3-D reach over 1 s (999 ms, 1000 samples), at rest at both ends: 0.3 m with a curve."""
    t = np.linspace(0.0, 0.999, N)
    p = t / t[-1]
    u = p**3 * (10 - 15 * p + 6 * p**2)
    return t, np.stack([0.3 * u, 0.1 * np.sin(np.pi * u), 0.05 * np.sin(2 * np.pi * u)], axis=1)


def moving_end_demo():
    """A 3-D demonstration still moving at 0.42 m/s when it ends (it never slows down at the goal)."""
    t = np.linspace(0.0, 0.999, N)
    p = t / t[-1]
    return t, np.stack([0.2 * np.sin(0.5 * np.pi * p) + 0.1 * p, 0.05 * np.sin(np.pi * p), 0.08 * p**2], axis=1)


def pose_demo():
    from scipy.spatial.transform import Rotation

    t, P = smooth_demo()
    p = t / t[-1]
    u = p**3 * (10 - 15 * p + 6 * p**2)
    Q = Rotation.from_rotvec(np.stack([0.8 * u, 0.3 * np.sin(np.pi * u), -0.5 * u], axis=1)).as_quat()
    return t, np.concatenate([P, Q], axis=1)  # x y z qx qy qz qw


def timed(call, repeat):
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
    return min(times), statistics.median(times)


def timed_steps(step, n_steps, repeat):
    best, med = timed(lambda: [step() for _ in range(n_steps)], repeat)
    return best / n_steps, med / n_steps


def rmse(A, B):
    n = min(len(A), len(B))
    return float(np.sqrt(np.mean(np.sum((A[:n] - B[:n]) ** 2, axis=1))))


def spring_damper_excess(t, Y, goal, tau):
    """max |y(t) - y_sd(t)| over tau <= t <= 3 tau, where y_sd is the plain critically damped spring-damper
    through the trajectory's own samples at tau and one step later: the part of the motion after tau that is not
    the spring-damper's (the forcing term's drift). Every solution of e'' + 2 w e' + w^2 e = 0 is
    e(s) = (A + B s) exp(-w s), so two samples fix it without differentiating. Also returns max |y - goal|."""
    k = int(np.argmin(np.abs(t - tau)))
    omega = math.sqrt(K) / tau
    h = t[k + 1] - t[k]
    A = Y[k] - goal
    B = ((Y[k + 1] - goal) * math.exp(omega * h) - A) / h
    s = (t[k:] - t[k])[:, None]
    reference = goal + (A + B * s) * np.exp(-omega * s)
    after = Y[k:]
    return float(np.linalg.norm(after - reference, axis=1).max()), float(np.linalg.norm(after - goal, axis=1).max())


def ms(pair):
    return f"{pair[0] * 1e3:8.3f} ms ({pair[1] * 1e3:.3f})"


def us(pair):
    return f"{pair[0] * 1e6:8.2f} us ({pair[1] * 1e6:.2f})"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=20)
    args = parser.parse_args()
    repeat = args.repeat

    from movement_primitives.dmp import DMP as PeerDMP
    from movement_primitives.dmp import CartesianDMP as PeerCartesianDMP
    import movement_primitives

    print(f"learning.dmp vs movement_primitives {movement_primitives.__version__}; {N} samples, {N_BASIS} basis"
          f" functions, K={K:g} D={D:g}; load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    print(f"times: best of {repeat} (median)\n")
    rows = []

    # ------------------------------------------------------------------ 3-D: learn, rollout, step, RMSE
    t, Y = smooth_demo()
    ours = DMP(3, n_basis=N_BASIS, K=K, D=D)
    ours.fit(t, Y)  # compiles the kernels (cached) before timing
    ours.rollout()
    peer = PeerDMP(3, execution_time=t[-1], dt=t[1] - t[0], n_weights_per_dim=N_BASIS, alpha_y=D, beta_y=K / D)
    peer.imitate(t, Y)
    peer.open_loop()

    learn = timed(lambda: ours.fit(t, Y), repeat), timed(lambda: peer.imitate(t, Y), repeat)
    roll = timed(lambda: ours.rollout(), repeat), timed(lambda: peer.open_loop(), max(3, repeat // 4))
    rows += [("3-D learn", *learn), ("3-D rollout", *roll)]

    ours.reset()
    measured = Y[0].copy()
    step_ours = timed_steps(lambda: ours.step(0.01, measured), 300, max(3, repeat // 2))
    ours.reset()
    step_ours_open = timed_steps(lambda: ours.step(0.01), 300, max(3, repeat // 2))
    peer.configure(start_y=Y[0], goal_y=Y[-1])
    peer.reset()
    y_peer, yd_peer = Y[0].copy(), np.zeros(3)
    step_peer = timed_steps(lambda: peer.step(y_peer, yd_peer), 300, max(3, repeat // 2))
    rows += [("closed-loop step (with y_measured)", step_ours, step_peer)]

    t_ours, Y_ours = ours.rollout()
    t_peer, Y_peer = peer.open_loop()
    rmse_ours, rmse_peer = rmse(Y_ours, Y), rmse(Y_peer, Y)
    # The same 1000 samples over exactly 1 s (dt = 1/999 s, not a round number): sample counts of both.
    t1 = np.linspace(0.0, 1.0, N)
    ours_1s = DMP(3, n_basis=N_BASIS, K=K, D=D)
    ours_1s.fit(t1, Y)
    peer_1s = PeerDMP(3, execution_time=1.0, dt=t1[1] - t1[0], n_weights_per_dim=N_BASIS, alpha_y=D, beta_y=K / D)
    peer_1s.imitate(t1, Y)
    counts_1s = len(ours_1s.rollout()[0]), len(peer_1s.open_loop()[0])

    # ------------------------------------------------------------------ 7-D pose: learn, rollout
    tp, P = pose_demo()
    P_wxyz = np.concatenate([P[:, :3], P[:, 6:7], P[:, 3:6]], axis=1)
    cart = CartesianDMP(n_basis=N_BASIS, K=K, D=D)
    cart.fit(tp, P)
    cart.rollout()
    peer_cart = PeerCartesianDMP(execution_time=tp[-1], dt=tp[1] - tp[0], n_weights_per_dim=N_BASIS,
                                 alpha_y=D, beta_y=K / D)
    peer_cart.imitate(tp, P_wxyz)
    peer_cart.open_loop()
    learn7 = timed(lambda: cart.fit(tp, P), repeat), timed(lambda: peer_cart.imitate(tp, P_wxyz), max(3, repeat // 4))
    roll7 = timed(lambda: cart.rollout(), repeat), timed(lambda: peer_cart.open_loop(), max(3, repeat // 4))
    rows += [("7-D pose learn", *learn7), ("7-D pose rollout", *roll7)]
    _, Pr = cart.rollout()
    _, Pp = peer_cart.open_loop()
    pos_rmse_ours, pos_rmse_peer = rmse(Pr[:, :3], P[:, :3]), rmse(Pp[:, :3], P[:, :3])
    from learning.dmp.quaternion import rotation_vectors_between

    n = min(len(Pp), len(P))
    ang_ours = float(np.sqrt(np.mean(np.linalg.norm(rotation_vectors_between(P[:, 3:7], Pr[:, 3:7]), axis=1) ** 2)))
    Pp_xyzw = np.concatenate([Pp[:n, 4:7], Pp[:n, 3:4]], axis=1)
    ang_peer = float(np.sqrt(np.mean(np.linalg.norm(rotation_vectors_between(P[:n, 3:7], Pp_xyzw), axis=1) ** 2)))

    # ------------------------------------------------------------------ post-tau drift
    tm, M = moving_end_demo()
    tau = tm[-1]
    moving = DMP(3, n_basis=N_BASIS, K=K, D=D)
    moving.fit(tm, M)
    moving.reset()
    dt = tm[1] - tm[0]
    steps = round(3 * tau / dt)
    M_ours = np.array([moving.step(dt)[0] for _ in range(steps)])
    M_ours = np.concatenate([M[:1], M_ours])
    t_ours_m = np.arange(steps + 1) * dt
    peer_m = PeerDMP(3, execution_time=tau, dt=dt, n_weights_per_dim=N_BASIS, alpha_y=D, beta_y=K / D)
    peer_m.imitate(tm, M)
    t_peer_m, M_peer = peer_m.open_loop(run_t=3 * tau)
    drift_ours, over_ours = spring_damper_excess(t_ours_m, M_ours, M[-1], tau)
    drift_peer, over_peer = spring_damper_excess(t_peer_m, M_peer, M[-1], tau)

    # ------------------------------------------------------------------ report
    print(f"{'':38s} {'learning.dmp':>24s} {'movement_primitives':>26s}   ratio  target")
    for name, a, b in rows:
        fmt = us if "step" in name else ms
        ratio = a[0] / b[0]
        target = "<= 10 us" if "step" in name else "<= 0.5"
        met = (a[0] <= 10e-6) if "step" in name else ratio <= 0.5
        print(f"{name:38s} {fmt(a):>24s} {fmt(b):>26s}   {ratio:5.3f}  {target} {'met' if met else 'MISSED'}")
    print(f"{'step without y_measured':38s} {us(step_ours_open):>24s}")
    print()
    print(f"{'3-D reproduction RMSE':38s} {rmse_ours * 1e3:21.3f} mm {rmse_peer * 1e3:23.3f} mm"
          f"   {'met' if rmse_ours <= rmse_peer else 'MISSED'} (no worse)")
    print(f"{'rollout samples, 1000 over 0.999 s':38s} {len(t_ours):24d} {len(t_peer):26d}")
    print(f"{'rollout samples, 1000 over 1 s':38s} {counts_1s[0]:24d} {counts_1s[1]:26d}")
    print(f"{'7-D pose reproduction, position':38s} {pos_rmse_ours * 1e3:21.3f} mm {pos_rmse_peer * 1e3:23.3f} mm")
    print(f"{'7-D pose reproduction, orientation':38s} {math.degrees(ang_ours):20.3f} deg"
          f" {math.degrees(ang_peer):22.3f} deg")
    print(f"{'after tau, demo ending while moving:':38s}")
    print(f"{'  drift from the spring-damper':38s} {drift_ours * 1e3:21.2e} mm {drift_peer * 1e3:23.3f} mm"
          f"   {'met' if drift_ours < 1e-6 else 'MISSED'} (none)")
    print(f"{'  max distance from goal, tau..3 tau':38s} {over_ours * 1e3:21.3f} mm {over_peer * 1e3:23.3f} mm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
