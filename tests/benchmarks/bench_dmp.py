"""learning.dmp against movement_primitives 0.9.1, side by side in one run (issue 4's targets).

    .venv/bin/pip install -e '.[benchmark]'    # movement_primitives (and pytransform3d, which it imports)
    .venv/bin/python tests/benchmarks/bench_dmp.py [--repeat 20]
    .venv/bin/python tests/benchmarks/bench_dmp.py --tiny

Prints, for both libraries on the same demonstrations (1000 samples, 50 basis functions, K = 100, D = 20, i.e.
movement_primitives' alpha_y = 20, beta_y = 5): 3-D learn, rollout and one closed-loop step; 7-D pose learn and
rollout; reproduction RMSE on a smooth 3-D demonstration; the drift after tau on a demonstration that ends while
moving. Times are the best of --repeat runs (the median in brackets): the cores may be shared, say so when
quoting them. movement_primitives orders quaternions w x y z; the conversion happens outside the timed calls.

Then curves with sharp turns, handwriting-like 2-D shapes of this benchmark's own (W, Z, N and a zigzag, 40 mm
across, corners rounded to about 1.5 mm, slowing at each corner, 3.5-5 s, 1000 samples; 7 demonstrations of each,
their corners moved by 1 mm at random, seeded): every demonstration fitted alone by both (50 basis functions,
K = 100, D = 20; movement_primitives with smooth_scaling=True, the same start term as learning.dmp's, and its
rk4-cython step) and rolled out from its own start to its own goal over its own duration, integrated (neither
snaps the last sample to the goal). Per shape and over all: the mean reproduction RMSE and the largest
final-point error (the sample at tau against the demonstration's last), both side by side, the demonstrations on
which learning.dmp is worse, and the time of one fit + rollout (the mean over the demonstrations of the best of 3
runs of each, 1 with --tiny).
Without movement_primitives (the `benchmark` extra, which `make test` does not install) its column says skipped
and learning.dmp's figures still come.

--tiny is the smallest budget, a check that the benchmark runs (the test suite runs it; its figures say little):
--repeat 1 (the peer's rollouts and the steps still at least 3 runs, as at any budget), 2 demonstrations of each
sharp-turn shape, timed once.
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

#: The sharp-turn shapes' corners (mm), written from the first to the last.
SHAPES = {
    "W": [(-40, 30), (-30, -10), (-20, 20), (-10, -10), (0, 30)],
    "Z": [(-40, 30), (0, 30), (-40, -10), (0, -10)],
    "N": [(-40, -10), (-40, 30), (0, -10), (0, 30)],
    "zigzag": [(-40, 0), (-32, 25), (-24, 0), (-16, 25), (-8, 0), (0, 25)],
}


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


def sharp_turn_demo(corners, rng, n=N, radius=1.5):
    """One handwriting-like demonstration through `corners` (mm, each moved by N(0, 1 mm)): the polyline's
    corners rounded by a Gaussian of `radius` mm along the path, the speed along the path following the
    two-thirds power law (speed ~ curvature^(-1/3), so it slows at each corner) and the whole stroke
    minimum-jerk in that law's time, at rest at both ends; 3.5-5 s. Returns t (n,) s and Y (n, 2) in metres."""
    from scipy.ndimage import gaussian_filter1d

    corners = np.asarray(corners, dtype=float) + rng.normal(0.0, 1.0, (len(corners), 2))
    lengths = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(corners, axis=0), axis=1))])
    arc = np.linspace(0.0, lengths[-1], 20000)
    step = arc[1] - arc[0]
    path = np.stack([np.interp(arc, lengths, corners[:, j]) for j in range(2)], axis=1)
    path = gaussian_filter1d(path, radius / step, axis=0, mode="nearest")
    d1 = np.gradient(path, step, axis=0)
    d2 = np.gradient(d1, step, axis=0)
    curvature = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.linalg.norm(d1, axis=1) ** 3
    speed = (curvature + 0.02) ** (-1.0 / 3.0)  # 0.02 / mm: the straight parts are not infinitely fast
    law_time = np.concatenate([[0.0], np.cumsum(step / speed[1:])])
    duration = rng.uniform(3.5, 5.0)
    t = np.linspace(0.0, duration, n)
    p = t / duration
    progress = (p**3 * (10 - 15 * p + 6 * p**2)) * law_time[-1]
    return t, np.stack([np.interp(progress, law_time, path[:, j]) for j in range(2)], axis=1) / 1000.0


def sharp_turns(n_demos, runs, have_peer):
    """Per shape: (name, ours, peer, n_worse_rmse, n_worse_final), ours/peer = (rmse list, final-point error list,
    seconds list: the best of `runs` fits + rollouts) over its demonstrations (peer None without
    movement_primitives)."""
    if have_peer:
        from movement_primitives.dmp import DMP as PeerDMP
    rng = np.random.default_rng(17)
    warm = DMP(2, n_basis=N_BASIS, K=K, D=D)
    warm.fit(*sharp_turn_demo(SHAPES["W"], rng))
    warm.rollout()
    results = []
    for name, corners in SHAPES.items():
        ours, peer = ([], [], []), ([], [], [])
        for _ in range(n_demos):
            t, Y = sharp_turn_demo(corners, rng)

            def fit_ours(t=t, Y=Y):
                dmp = DMP(2, n_basis=N_BASIS, K=K, D=D)
                dmp.fit(t, Y)
                return dmp.rollout()

            seconds, (_, Yr) = best_of(fit_ours, runs)
            ours[2].append(seconds)
            ours[0].append(rmse(Yr, Y))
            ours[1].append(float(np.linalg.norm(Yr[-1] - Y[-1])))
            if not have_peer:
                continue

            def fit_peer(t=t, Y=Y):
                other = PeerDMP(2, execution_time=t[-1], dt=t[1] - t[0], n_weights_per_dim=N_BASIS, alpha_y=D,
                                beta_y=K / D, smooth_scaling=True)
                other.imitate(t, Y)
                return other.open_loop(step_function="rk4-cython")

            seconds, (tp, Yp) = best_of(fit_peer, runs)
            peer[2].append(seconds)
            peer[0].append(rmse(Yp, Y))  # its grid is t's, with one sample past tau where rounding adds it
            peer[1].append(float(np.linalg.norm(Yp[int(np.argmin(np.abs(tp - t[-1])))] - Y[-1])))
        worse = (sum(a > b for a, b in zip(ours[0], peer[0])), sum(a > b for a, b in zip(ours[1], peer[1])))
        results.append((name, ours, peer if have_peer else None, *worse))
    return results


def best_of(call, runs):
    """(the shortest of `runs` calls in s, the last call's result)."""
    best = math.inf
    for _ in range(runs):
        start = time.perf_counter()
        result = call()
        best = min(best, time.perf_counter() - start)
    return best, result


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
    parser.add_argument("--repeat", type=int, help="timed runs of each call, the best kept (default 20; --tiny: 1)")
    parser.add_argument("--tiny", action="store_true", help="the smallest budget: a check that it runs")
    args = parser.parse_args()
    repeat = args.repeat if args.repeat is not None else 1 if args.tiny else 20
    if args.tiny:
        print("bench_dmp --tiny: the smallest budget, a check that the benchmark runs; not figures to quote")

    try:
        from movement_primitives.dmp import DMP as PeerDMP
        from movement_primitives.dmp import CartesianDMP as PeerCartesianDMP
        import movement_primitives
    except ImportError as e:
        # The peer is in the optional `benchmark` extra, which `make test` does not install: learning.dmp's own
        # figures still come, the peer's columns say skipped.
        peer_name = None
        print(f"movement_primitives is not installed ({e}): its column is skipped, learning.dmp's figures only "
              f"(.venv/bin/pip install -e '.[benchmark]' for the comparison)")
    else:
        peer_name = f"movement_primitives {movement_primitives.__version__}"
    have_peer = peer_name is not None

    print(f"learning.dmp vs {peer_name or 'movement_primitives (skipped: not installed)'}; {N} samples, {N_BASIS} "
          f"basis functions, K={K:g} D={D:g}; load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    print(f"times: best of {repeat} (median)\n")
    rows = []

    # ------------------------------------------------------------------ 3-D: learn, rollout, step, RMSE
    t, Y = smooth_demo()
    ours = DMP(3, n_basis=N_BASIS, K=K, D=D)
    ours.fit(t, Y)  # compiles the kernels (cached) before timing
    ours.rollout()
    if have_peer:
        peer = PeerDMP(3, execution_time=t[-1], dt=t[1] - t[0], n_weights_per_dim=N_BASIS, alpha_y=D, beta_y=K / D)
        peer.imitate(t, Y)
        peer.open_loop()

    learn = (timed(lambda: ours.fit(t, Y), repeat),
             timed(lambda: peer.imitate(t, Y), repeat) if have_peer else None)
    roll = (timed(lambda: ours.rollout(), repeat),
            timed(lambda: peer.open_loop(), max(3, repeat // 4)) if have_peer else None)
    rows += [("3-D learn", *learn), ("3-D rollout", *roll)]

    ours.reset()
    measured = Y[0].copy()
    step_ours = timed_steps(lambda: ours.step(0.01, measured), 300, max(3, repeat // 2))
    ours.reset()
    step_ours_open = timed_steps(lambda: ours.step(0.01), 300, max(3, repeat // 2))
    step_peer = None
    if have_peer:
        peer.configure(start_y=Y[0], goal_y=Y[-1])
        peer.reset()
        y_peer, yd_peer = Y[0].copy(), np.zeros(3)
        step_peer = timed_steps(lambda: peer.step(y_peer, yd_peer), 300, max(3, repeat // 2))
    rows += [("closed-loop step (with y_measured)", step_ours, step_peer)]

    t_ours, Y_ours = ours.rollout()
    rmse_ours = rmse(Y_ours, Y)
    # The same 1000 samples over exactly 1 s (dt = 1/999 s, not a round number): sample counts of both.
    t1 = np.linspace(0.0, 1.0, N)
    ours_1s = DMP(3, n_basis=N_BASIS, K=K, D=D)
    ours_1s.fit(t1, Y)
    counts_1s = len(ours_1s.rollout()[0]), None
    t_peer = rmse_peer = None
    if have_peer:
        t_peer, Y_peer = peer.open_loop()
        rmse_peer = rmse(Y_peer, Y)
        peer_1s = PeerDMP(3, execution_time=1.0, dt=t1[1] - t1[0], n_weights_per_dim=N_BASIS, alpha_y=D,
                          beta_y=K / D)
        peer_1s.imitate(t1, Y)
        counts_1s = counts_1s[0], len(peer_1s.open_loop()[0])

    # ------------------------------------------------------------------ 7-D pose: learn, rollout
    tp, P = pose_demo()
    P_wxyz = np.concatenate([P[:, :3], P[:, 6:7], P[:, 3:6]], axis=1)
    cart = CartesianDMP(n_basis=N_BASIS, K=K, D=D)
    cart.fit(tp, P)
    cart.rollout()
    if have_peer:
        peer_cart = PeerCartesianDMP(execution_time=tp[-1], dt=tp[1] - tp[0], n_weights_per_dim=N_BASIS,
                                     alpha_y=D, beta_y=K / D)
        peer_cart.imitate(tp, P_wxyz)
        peer_cart.open_loop()
    learn7 = (timed(lambda: cart.fit(tp, P), repeat),
              timed(lambda: peer_cart.imitate(tp, P_wxyz), max(3, repeat // 4)) if have_peer else None)
    roll7 = (timed(lambda: cart.rollout(), repeat),
             timed(lambda: peer_cart.open_loop(), max(3, repeat // 4)) if have_peer else None)
    rows += [("7-D pose learn", *learn7), ("7-D pose rollout", *roll7)]
    _, Pr = cart.rollout()
    pos_rmse_ours = rmse(Pr[:, :3], P[:, :3])
    from learning.dmp.quaternion import rotation_vectors_between

    ang_ours = float(np.sqrt(np.mean(np.linalg.norm(rotation_vectors_between(P[:, 3:7], Pr[:, 3:7]), axis=1) ** 2)))
    pos_rmse_peer = ang_peer = None
    if have_peer:
        _, Pp = peer_cart.open_loop()
        pos_rmse_peer = rmse(Pp[:, :3], P[:, :3])
        n = min(len(Pp), len(P))
        Pp_xyzw = np.concatenate([Pp[:n, 4:7], Pp[:n, 3:4]], axis=1)
        ang_peer = float(np.sqrt(np.mean(np.linalg.norm(rotation_vectors_between(P[:n, 3:7], Pp_xyzw), axis=1)
                                         ** 2)))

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
    drift_ours, over_ours = spring_damper_excess(t_ours_m, M_ours, M[-1], tau)
    drift_peer = over_peer = None
    if have_peer:
        peer_m = PeerDMP(3, execution_time=tau, dt=dt, n_weights_per_dim=N_BASIS, alpha_y=D, beta_y=K / D)
        peer_m.imitate(tm, M)
        t_peer_m, M_peer = peer_m.open_loop(run_t=3 * tau)
        drift_peer, over_peer = spring_damper_excess(t_peer_m, M_peer, M[-1], tau)

    # ------------------------------------------------------------------ sharp turns
    n_demos = 2 if args.tiny else 7
    turns = sharp_turns(n_demos, 1 if args.tiny else 3, have_peer)

    # ------------------------------------------------------------------ report
    def peer_cell(value, text, width):
        return f"{text(value) if value is not None else 'skipped':>{width}s}"

    print(f"{'':38s} {'learning.dmp':>24s} {'movement_primitives':>26s}   ratio  target")
    for name, a, b in rows:
        fmt = us if "step" in name else ms
        if "step" in name:
            target, met = "<= 10 us", "met" if a[0] <= 10e-6 else "MISSED"
        else:
            target, met = "<= 0.5", ("met" if a[0] / b[0] <= 0.5 else "MISSED") if b else "(no peer)"
        ratio = f"{a[0] / b[0]:5.3f}" if b else f"{'-':>5s}"
        print(f"{name:38s} {fmt(a):>24s} {peer_cell(b, fmt, 26)}   {ratio}  {target} {met}")
    print(f"{'step without y_measured':38s} {us(step_ours_open):>24s}")
    print()
    rmse_met = ("met" if rmse_ours <= rmse_peer else "MISSED") if have_peer else "(no peer)"
    print(f"{'3-D reproduction RMSE':38s} {rmse_ours * 1e3:21.4f} mm "
          f"{peer_cell(rmse_peer, lambda v: f'{v * 1e3:.4f} mm', 26)}   {rmse_met} (no worse)")
    print(f"{'rollout samples, 1000 over 0.999 s':38s} {len(t_ours):24d} "
          f"{peer_cell(t_peer, lambda v: str(len(v)), 26)}")
    print(f"{'rollout samples, 1000 over 1 s':38s} {counts_1s[0]:24d} {peer_cell(counts_1s[1], str, 26)}")
    print(f"{'7-D pose reproduction, position':38s} {pos_rmse_ours * 1e3:21.4f} mm "
          f"{peer_cell(pos_rmse_peer, lambda v: f'{v * 1e3:.4f} mm', 26)}")
    print(f"{'7-D pose reproduction, orientation':38s} {math.degrees(ang_ours):20.4f} deg"
          f" {peer_cell(ang_peer, lambda v: f'{math.degrees(v):.4f} deg', 26)}")
    print(f"{'after tau, demo ending while moving:':38s}")
    print(f"{'  drift from the spring-damper':38s} {drift_ours * 1e3:21.2e} mm "
          f"{peer_cell(drift_peer, lambda v: f'{v * 1e3:.3f} mm', 26)}"
          f"   {'met' if drift_ours < 1e-6 else 'MISSED'} (none)")
    print(f"{'  max distance from goal, tau..3 tau':38s} {over_ours * 1e3:21.3f} mm "
          f"{peer_cell(over_peer, lambda v: f'{v * 1e3:.3f} mm', 26)}")

    print(f"\nsharp turns: 2-D shapes 40 mm across, {n_demos} demonstrations each, {N} samples over 3.5-5 s, "
          f"{N_BASIS} basis functions; the peer with smooth_scaling=True, rk4-cython")
    print(f"{'':10s} {'mean RMSE (mm)':>25s} {'largest final-point error (mm)':>32s} {'ours worse on':>16s} "
          f"{'fit + rollout (ms)':>22s}")
    print(f"{'shape':10s} {'learning.dmp':>12s} {'peer':>12s} {'learning.dmp':>16s} {'peer':>15s} "
          f"{'RMSE':>7s} {'final':>8s} {'learning.dmp':>12s} {'peer':>9s}")

    def turn_row(name, ours, peer, worse_rmse, worse_final, total):
        def cell(value, width, digits):
            return f"{value:{width}.{digits}f}" if value is not None else f"{'skipped':>{width}s}"
        p = peer or ((None,), (None,), (None,))
        mean_peer_rmse = float(np.mean(p[0])) * 1e3 if peer else None
        max_peer_final = float(np.max(p[1])) * 1e3 if peer else None
        mean_peer_time = float(np.mean(p[2])) * 1e3 if peer else None
        worse = f"{worse_rmse}/{total}" if peer else "-"
        worse_f = f"{worse_final}/{total}" if peer else "-"
        print(f"{name:10s} {np.mean(ours[0]) * 1e3:12.4f} {cell(mean_peer_rmse, 12, 4)} "
              f"{np.max(ours[1]) * 1e3:16.5f} {cell(max_peer_final, 15, 5)} {worse:>7s} {worse_f:>8s} "
              f"{np.mean(ours[2]) * 1e3:12.2f} {cell(mean_peer_time, 9, 1)}")

    for name, ours, peer, worse_rmse, worse_final in turns:
        turn_row(name, ours, peer, worse_rmse, worse_final, n_demos)
    every = tuple(sum((list(r[1][i]) for r in turns), []) for i in range(3))
    every_peer = tuple(sum((list(r[2][i]) for r in turns), []) for i in range(3)) if have_peer else None
    total_worse = (sum(r[3] for r in turns), sum(r[4] for r in turns))
    turn_row("all", every, every_peer, *total_worse, n_demos * len(turns))
    if have_peer:
        rmse_ok = np.mean(every[0]) <= np.mean(every_peer[0])
        final_ok = np.max(every[1]) <= np.max(every_peer[1])
        speed = np.mean(every_peer[2]) / np.mean(every[2])
        print(f"sharp turns: mean RMSE {'met' if rmse_ok else 'MISSED'}, largest final-point error "
              f"{'met' if final_ok else 'MISSED'} (no worse than the peer); fit + rollout {speed:.1f} times "
              f"faster")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
