"""The safety filter: every rule, alone and together, on a linear stand-in for the arm's kinematics (p = p0 + J q)
so that each rule's geometry is exact; plus randomised commands whose output must satisfy every hard limit."""

import dataclasses
import math

import numpy as np
import pytest

from controller import safety
from controller.config import load_config
from drivers.jaco.limits import arm_info

DEG = math.pi / 180
INFO = arm_info(command_timeout_s=0.1)
# Joints 1-3 move the hand along x, y, z at 1 m/rad; joints 4-6 only turn it.
J = np.hstack([np.eye(3), np.zeros((3, 3))])
FAR_MOUTH = np.array([5.0, 5.0, 5.0])


def section(**changes):
    """The default [safety] settings with `changes` (not checked here: limits_from_config's own checks are tested)."""
    return dataclasses.replace(load_config(None).settings.safety, **changes)


def make_limits(**changes):
    return safety.limits_from_config(section(**changes), INFO, 100.0)


LIMITS = make_limits()
Q_MID = np.array([0.0, math.pi, math.pi, 0.0, 0.0, 0.0])  # well inside joints 2 and 3


class Arm:
    """Integrates the filter's output for `steps` periods: the closed loop the service runs."""

    def __init__(self, limits=LIMITS, q=Q_MID, p0=np.zeros(3), mouth=FAR_MOUTH):
        self.limits, self.q, self.p0, self.mouth = limits, q.astype(float).copy(), p0, mouth
        self.dq = np.zeros(6)
        self.ddq = np.zeros(6)
        self.history = []

    @property
    def p(self):
        return self.p0 + J @ (self.q - Q_MID)

    def step(self, target):
        r = safety.filter_velocity(self.limits, self.q, self.p, J, np.asarray(target, float), self.dq, self.ddq,
                                   self.mouth)
        self.ddq, self.dq = r.ddq_rad_s2, r.dq_rad_s
        self.q = self.q + self.dq * self.limits.dt_s
        self.history.append(r)
        return r


def test_defaults_are_the_documented_figures():
    assert np.allclose(LIMITS.speed_rad_s / DEG, [10, 10, 10, 20, 20, 20])
    assert LIMITS.ee_speed_m_s == 0.2 and LIMITS.face_speed_m_s == 0.05 and LIMITS.face_radius_m == 0.2
    # joints 2 and 3 keep 5 degrees from their limits; the continuous joints have none
    assert np.isclose(LIMITS.lower_rad[1], 52 * DEG) and np.isclose(LIMITS.upper_rad[1], 308 * DEG)
    assert np.isclose(LIMITS.lower_rad[2], 24 * DEG) and np.isclose(LIMITS.upper_rad[2], 336 * DEG)
    assert np.isinf(LIMITS.lower_rad[0]) and np.isinf(LIMITS.upper_rad[5])


@pytest.mark.parametrize("key,value,message", [
    ("joint_speed_deg_s", [40.0, 10, 10, 20, 20, 20], "joint 1 at 40 deg/s exceeds the arm's maximum 36"),
    ("joint_speed_deg_s", [10.0, 10, 10, 20, 20, 50], "joint 6 at 50 deg/s exceeds the arm's maximum 48"),
    ("joint_speed_deg_s", [10.0, 10, 10], "needs 6 positive numbers"),
    ("joint_accel_deg_s2", [300.0] * 6, "joint_accel_deg_s2"),
    ("face_speed_max_m_s", 0.3, "must not exceed ee_speed_max_m_s"),
    ("workspace", [0, 0, 0, 1, 1], "a box is"),
    ("keep_out", [[0, 0, 0, -1, 1, 1]], "keep_out[0]"),
    ("joint_margin_deg", -1.0, "must not be negative"),
])
def test_bad_limits_are_refused_with_the_key(key, value, message):
    with pytest.raises(ValueError) as e:
        make_limits(**{key: value})
    assert message in str(e.value)


def test_invalid_commands_become_zero():
    for bad in ([np.nan] * 6, [0.1] * 5, [np.inf, 0, 0, 0, 0, 0]):
        r = safety.filter_velocity(LIMITS, Q_MID, np.zeros(3), J, np.asarray(bad, float), np.zeros(6),
                                   np.zeros(6), FAR_MOUTH)
        assert np.all(r.dq_rad_s == 0) and safety.INVALID in r.limited


def test_rest_stays_at_rest():
    r = safety.filter_velocity(LIMITS, Q_MID, np.zeros(3), J, np.zeros(6), np.zeros(6), np.zeros(6), FAR_MOUTH)
    assert np.all(r.dq_rad_s == 0) and r.limited == ()


def test_ramps_up_within_acceleration_and_jerk_and_reaches_the_target():
    arm = Arm()
    target = np.array([0.0, 0.0, 0.0, 0.1, -0.2, 0.15])  # wrist joints, no hand translation
    prev_a = np.zeros(6)
    prev_v = np.zeros(6)
    for _ in range(300):
        r = arm.step(target)
        a = (r.dq_rad_s - prev_v) / LIMITS.dt_s  # the period's mean acceleration
        assert np.all(np.abs(a) <= LIMITS.accel_rad_s2 + 1e-9)
        assert np.all(np.abs(a - prev_a) <= LIMITS.jerk_rad_s3 * LIMITS.dt_s + 1e-9)
        prev_a, prev_v = a, r.dq_rad_s
    assert np.allclose(arm.dq, target, atol=1e-9)


def test_soft_stop_decelerates_monotonically_within_the_limits():
    arm = Arm()
    arm.dq = np.array([0.0, 0.0, 0.0, 0.3, -0.3, 0.2])
    speeds = []
    for _ in range(200):
        before = arm.dq
        r = arm.step(np.zeros(6))
        assert np.all(np.abs(r.dq_rad_s - before) <= LIMITS.accel_rad_s2 * LIMITS.dt_s + 1e-9)
        speeds.append(np.abs(arm.dq).max())
    assert all(b <= a + 1e-12 for a, b in zip(speeds, speeds[1:]))
    # first period already decelerates; stopped within v/a + a/j (plus a period)
    assert speeds[0] < 0.3
    t_stop = 0.3 / LIMITS.accel_rad_s2[3] + LIMITS.accel_rad_s2[3] / LIMITS.jerk_rad_s3[3] + 0.02
    assert speeds[int(t_stop / LIMITS.dt_s)] == 0.0


def test_stop_never_accelerates_away_while_the_jerk_bound_unwinds():
    arm = Arm()
    arm.dq = np.array([0.0, 0.0, 0.0, 0.2, 0.0, 0.0])
    arm.ddq = np.array([0.0, 0.0, 0.0, LIMITS.accel_rad_s2[3], 0.0, 0.0])  # was accelerating hard
    r = arm.step(np.zeros(6))
    assert r.dq_rad_s[3] <= 0.2


def test_joint_speed_profile_scales_uniformly_keeping_direction():
    fast = dict(joint_accel_deg_s2=[200.0] * 6, joint_jerk_deg_s3=[1e4] * 6)
    limits = make_limits(**fast)
    arm = Arm(limits)
    target = np.array([0.0, 0.0, 0.0, 2.0, 1.0, 0.0])
    for _ in range(400):
        r = arm.step(target)
    assert np.all(np.abs(arm.dq) <= limits.speed_rad_s + 1e-12)
    assert safety.JOINT_SPEED in r.limited
    assert np.isclose(arm.dq[3] / arm.dq[4], 2.0)  # direction kept
    assert np.isclose(abs(arm.dq[3]), 20 * DEG)


def test_joint_position_limit_with_margin_is_never_crossed():
    q = Q_MID.copy()
    q[1] = 300 * DEG  # 8 degrees below joint 2's hard limit, 3 below the margin
    arm = Arm(make_limits(workspace=[-9.0, -9, -9, 9, 9, 9]), q=q)
    for _ in range(500):
        arm.step(np.array([0.0, 1.0, 0.0, 0.0, 0.0, 0.0]))
        assert arm.q[1] <= LIMITS.upper_rad[1] + 1e-9
    assert arm.q[1] > LIMITS.upper_rad[1] - 2 * DEG  # it got close, it was not frozen far away
    assert safety.JOINT_POSITION in arm.history[-1].limited


def test_past_the_margin_only_motion_away_from_the_limit_passes():
    q = Q_MID.copy()
    q[2] = 20 * DEG  # inside joint 3's margin (limit 19, margin to 24)
    arm = Arm(q=q)
    arm.dq = np.zeros(6)
    for _ in range(30):
        arm.step(np.array([0.0, 0.0, -0.1, 0.0, 0.0, 0.0]))
    assert np.all(np.array([h.dq_rad_s[2] for h in arm.history]) == 0.0)
    for _ in range(30):
        arm.step(np.array([0.0, 0.0, 0.1, 0.0, 0.0, 0.0]))
    assert arm.dq[2] > 0


def test_end_effector_speed_capped_and_face_zone_slower():
    fast = dict(joint_speed_deg_s=[36.0, 36, 36, 48, 48, 48], joint_accel_deg_s2=[200.0] * 6,
                joint_jerk_deg_s3=[1e4] * 6)
    limits = make_limits(**fast)
    far = Arm(limits, mouth=np.array([3.0, 0, 0]))
    for _ in range(200):
        far.step(np.array([0.4, 0.4, 0.0, 0, 0, 0]))
    assert np.isclose(np.linalg.norm(J @ far.dq), 0.2)
    assert safety.EE_SPEED in far.history[-1].limited
    near = Arm(limits, mouth=np.array([0.1, 0.0, 0.0]))
    for _ in range(5):
        r = near.step(np.array([0.0, 0.0, 0.4, 0, 0, 0]))
    assert np.linalg.norm(J @ near.dq) <= 0.05 + 1e-12 and safety.FACE_SPEED in r.limited
    unknown = Arm(limits, mouth=None)
    for _ in range(200):
        unknown.step(np.array([0.4, 0.0, 0.0, 0, 0, 0]))
    assert np.linalg.norm(J @ unknown.dq) <= 0.05 + 1e-12


def test_approaching_the_mouth_slows_down_before_the_face_zone():
    fast = dict(joint_speed_deg_s=[36.0, 36, 36, 48, 48, 48], joint_accel_deg_s2=[200.0] * 6,
                joint_jerk_deg_s3=[1e4] * 6)
    limits = make_limits(**fast)
    mouth = np.array([0.6, 0.0, 0.0])
    arm = Arm(limits, mouth=mouth)
    for _ in range(600):
        arm.step(np.array([0.6, 0.0, 0.0, 0, 0, 0]))
        speed = np.linalg.norm(J @ arm.dq)
        distance = np.linalg.norm(arm.p - mouth)
        if distance <= limits.face_radius_m:
            assert speed <= limits.face_speed_m_s + 1e-9
        assert speed <= limits.ee_speed_m_s + 1e-9
    assert np.linalg.norm(arm.p - mouth) < 0.05  # it can still come close, slowly


def test_workspace_wall_holds_and_sliding_along_it_passes():
    limits = make_limits(workspace=[-0.3, -0.3, -0.3, 0.3, 0.3, 0.3])
    arm = Arm(limits)
    for _ in range(600):
        arm.step(np.array([0.17, 0.0, 0.0, 0, 0, 0]))
        assert arm.p[0] <= 0.3 + 1e-9
    assert arm.p[0] > 0.25 and safety.WORKSPACE in arm.history[-1].limited
    # along the wall (y only) the wall does not slow it
    for _ in range(100):
        r = arm.step(np.array([0.0, 0.1, 0.0, 0, 0, 0]))
    assert np.isclose(arm.dq[1], 0.1) and safety.WORKSPACE not in r.limited


def test_outside_the_workspace_only_motion_back_in_passes():
    limits = make_limits(workspace=[-0.3, -0.3, -0.3, 0.3, 0.3, 0.3])
    arm = Arm(limits, p0=np.array([0.4, 0.0, 0.0]))
    for _ in range(20):
        arm.step(np.array([0.1, 0.0, 0.0, 0, 0, 0]))
    assert np.all(arm.dq == 0)
    for _ in range(50):
        arm.step(np.array([-0.1, 0.0, 0.0, 0, 0, 0]))
    assert arm.dq[0] < 0


def test_keep_out_box_is_never_entered_and_can_be_left():
    box = [0.2, -0.1, -0.1, 0.4, 0.1, 0.1]
    limits = make_limits(keep_out=[box])
    arm = Arm(limits)
    for _ in range(600):
        arm.step(np.array([0.17, 0.0, 0.0, 0, 0, 0]))
        assert arm.p[0] < 0.2
    assert arm.p[0] > 0.15 and safety.KEEP_OUT in arm.history[-1].limited
    # diagonal approach that passes above the box is not blocked
    arm2 = Arm(limits, p0=np.array([0.0, 0.0, 0.15]))
    for _ in range(300):
        arm2.step(np.array([0.17, 0.0, 0.0, 0, 0, 0]))
    assert arm2.p[0] > 0.4
    inside = Arm(limits, p0=np.array([0.25, 0.0, 0.0]))  # nearest face: x = 0.2
    for _ in range(10):
        inside.step(np.array([0.1, 0.0, 0.0, 0, 0, 0]))
    assert np.all(inside.dq == 0)
    for _ in range(50):
        inside.step(np.array([-0.1, 0.0, 0.0, 0, 0, 0]))
    assert inside.dq[0] < 0


def test_random_commands_always_satisfy_every_hard_limit():
    rng = np.random.default_rng(7)
    limits = make_limits(keep_out=[[0.3, -0.2, -0.2, 0.5, 0.2, 0.2]])
    for trial in range(300):
        q = Q_MID + rng.uniform(-1.5, 1.5, 6)
        p = rng.uniform(-0.8, 0.8, 3)
        jac = rng.normal(0, 0.5, (3, 6))
        dq_prev = rng.uniform(-0.5, 0.5, 6)
        ddq_prev = rng.uniform(-3, 3, 6)
        target = rng.normal(0, 2, 6) * (10 ** rng.uniform(-3, 1))
        mouth = rng.uniform(-0.5, 0.5, 3) if trial % 3 else None
        r = safety.filter_velocity(limits, q, p, jac, target, dq_prev, ddq_prev, mouth)
        dq = r.dq_rad_s
        assert np.all(np.isfinite(dq))
        assert np.all(np.abs(dq) <= limits.speed_rad_s + 1e-9)
        q_next = q + dq * limits.dt_s
        bounded = np.isfinite(limits.upper_rad)
        assert np.all((q_next[bounded] <= np.maximum(limits.upper_rad[bounded], q[bounded]) + 1e-9))
        assert np.all((q_next[bounded] >= np.minimum(limits.lower_rad[bounded], q[bounded]) - 1e-9))
        speed = np.linalg.norm(jac @ dq)
        cap = limits.face_speed_m_s if mouth is None or np.linalg.norm(p - mouth) <= limits.face_radius_m \
            else limits.ee_speed_m_s
        assert speed <= cap + 1e-9


def test_fingers_are_clipped_and_nan_holds():
    assert np.allclose(safety.filter_fingers(np.array([-1.0, 0.5, 2.0]), np.zeros(3)), [0, 0.5, 1])
    assert np.allclose(safety.filter_fingers(np.array([np.nan, 0, 0]), np.array([0.2, 0.3, 0.4])), [0.2, 0.3, 0.4])
