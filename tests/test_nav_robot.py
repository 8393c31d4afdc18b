"""The wheelchair model: footprint, differential-drive kinematics and limits, pure-pursuit tracking."""

import math

import numpy as np
import pytest

from s2p2_edge.errors import UsageError
from s2p2_edge.geometry import Pose2D, wrap_angle
from s2p2_edge.nav.robot import DiffDrive, PurePursuit, RobotModel, arc_offsets, integrate


# --------------------------------------------------------------------------- model


def test_footprint_dimensions_and_orientation():
    fp = RobotModel().footprint()
    assert fp.shape == (4, 2)
    assert np.ptp(fp[:, 0]) == pytest.approx(1.0) and np.ptp(fp[:, 1]) == pytest.approx(0.5)
    assert np.allclose(fp.mean(axis=0), 0.0)  # centred on the reference point
    x, y = fp[:, 0], fp[:, 1]
    signed_area = 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    assert signed_area == pytest.approx(0.5)  # positive: counter-clockwise
    assert RobotModel().circumradius == pytest.approx(math.hypot(0.5, 0.25))


@pytest.mark.parametrize(
    "bad",
    [
        dict(length=0.0),
        dict(width=-1.0),
        dict(max_speed=math.nan),
        dict(max_reverse=-0.1),
        dict(max_accel=0.0),
        dict(max_yaw_rate=math.inf),
    ],
)
def test_model_rejects_bad_values(bad):
    with pytest.raises(UsageError):
        RobotModel(**bad)


# --------------------------------------------------------------------------- diff drive


def test_straight_line_distance_is_v_times_t():
    drive, pose, vel = DiffDrive(), Pose2D(1.0, 2.0, math.radians(30)), (0.6, 0.0)
    for _ in range(25):
        pose, vel = drive.step(pose, vel, (0.6, 0.0), 0.1)
    assert vel == (0.6, 0.0)
    assert math.hypot(pose.x - 1.0, pose.y - 2.0) == pytest.approx(0.6 * 2.5, abs=1e-12)
    assert math.atan2(pose.y - 2.0, pose.x - 1.0) == pytest.approx(math.radians(30))
    assert pose.theta == pytest.approx(math.radians(30))


def test_full_circle_returns_to_start():
    drive, start = DiffDrive(), Pose2D(-1.0, 0.5, 0.3)
    pose, vel, w = start, (0.5, 1.0), 1.0
    n = 100
    dt = 2.0 * math.pi / w / n
    xs = []
    for _ in range(n):
        pose, vel = drive.step(pose, vel, (0.5, w), dt)
        xs.append((pose.x, pose.y))
    assert math.hypot(pose.x - start.x, pose.y - start.y) < 1e-9
    assert abs(float(wrap_angle(pose.theta - start.theta))) < 1e-9
    # the circle's radius is v / w, centred to the left of the start
    centre = start.to_world(np.array([0.0, 0.5]))
    assert np.allclose(np.hypot(*(np.array(xs) - centre).T), 0.5, atol=1e-9)


def test_exact_arc_matches_fine_integration():
    pose = Pose2D(0.3, -0.2, 1.0)
    exact = integrate(pose, 0.8, -0.9, 1.7)
    fine = pose
    for _ in range(20000):  # Euler with tiny steps converges to the arc
        fine = Pose2D(
            fine.x + 0.8 * math.cos(fine.theta) * 8.5e-5,
            fine.y + 0.8 * math.sin(fine.theta) * 8.5e-5,
            fine.theta - 0.9 * 8.5e-5,
        )
    assert math.hypot(exact.x - fine.x, exact.y - fine.y) < 1e-3
    dx, dy, _ = arc_offsets(1.0, 1e-12, 2.0)  # a tiny yaw rate is a straight line, no cancellation
    assert float(dx) == pytest.approx(2.0) and abs(float(dy)) < 1e-9


def test_velocity_and_acceleration_limits():
    model = RobotModel()
    drive = DiffDrive(model)
    pose = Pose2D(0.0, 0.0, 0.0)
    _, vel = drive.step(pose, (0.0, 0.0), (1.0, 1.0), 0.1)
    assert vel == pytest.approx((0.08, 0.25))
    _, vel = drive.step(pose, (1.0, 1.2), (5.0, 5.0), 0.1)
    assert vel == pytest.approx((1.0, 1.2))
    _, vel = drive.step(pose, (0.0, 0.0), (-1.0, 0.0), 0.1)
    assert vel[0] == 0.0  # the model never reverses
    rng = np.random.default_rng(3)
    vel = (0.0, 0.0)
    for _ in range(500):
        dt = float(rng.uniform(0.02, 0.3))
        command = tuple(rng.uniform(-3.0, 3.0, 2))
        new_pose, new_vel = drive.step(pose, vel, command, dt)
        assert 0.0 <= new_vel[0] <= model.max_speed and abs(new_vel[1]) <= model.max_yaw_rate
        assert abs(new_vel[0] - vel[0]) <= model.max_accel * dt + 1e-12
        assert abs(new_vel[1] - vel[1]) <= model.max_yaw_accel * dt + 1e-12
        assert math.hypot(new_pose.x - pose.x, new_pose.y - pose.y) <= new_vel[0] * dt + 1e-12
        pose, vel = new_pose, new_vel


def test_external_velocity_beyond_limits_brakes_hard():
    _, vel = DiffDrive().step(Pose2D(0, 0, 0), (2.0, 0.0), (2.0, 0.0), 0.1)
    assert vel[0] == pytest.approx(2.0 - 0.08)


@pytest.mark.parametrize(
    "args", [((0.0, 0.0), (0.5, 0.0), 0.0), ((0.0, 0.0), (math.nan, 0.0), 0.1), ((0.0,), (0.5, 0.0), 0.1)]
)
def test_step_rejects_bad_input(args):
    with pytest.raises(UsageError):
        DiffDrive().step(Pose2D(0, 0, 0), *args)


# --------------------------------------------------------------------------- pure pursuit


def test_pure_pursuit_straight_path():
    v, w = PurePursuit().command(np.array([[0.0, 0.0], [5.0, 0.0]]))
    assert v == pytest.approx(0.8) and abs(w) < 1e-12


def test_pure_pursuit_turns_towards_a_path_on_the_left_and_right():
    path = np.array([[0.0, 0.0], [1.0, 0.5], [2.0, 1.5]])
    v, w = PurePursuit().command(path)
    assert v > 0.0 and w > 0.0
    v2, w2 = PurePursuit().command(path * [1.0, -1.0])
    assert v2 == pytest.approx(v) and w2 == pytest.approx(-w)


def test_pure_pursuit_curvature_reaches_the_lookahead_point():
    pp = PurePursuit(lookahead_m=1.0, speed=0.5)
    path = np.array([[0.0, 0.0], [0.6, 0.0], [0.6, 3.0]])
    target = pp.target(path)
    assert math.hypot(*target) == pytest.approx(1.0)
    assert target == pytest.approx([0.6, 0.8])
    v, w = pp.command(path)
    # an arc of curvature w / v through the origin tangent to +x passes through the target
    x, y, _ = arc_offsets(v, w, np.linspace(0.0, 10.0, 20001))
    assert np.min(np.hypot(x - 0.6, y - 0.8)) < 1e-3


def test_pure_pursuit_turns_in_place_for_a_path_behind():
    v, w = PurePursuit().command(np.array([[0.0, 0.0], [-3.0, 0.2]]))
    assert v == 0.0 and w == pytest.approx(1.2)
    v, w = PurePursuit().command(np.array([[0.0, 0.0], [-0.5, -2.0]]))
    assert v == 0.0 and w == pytest.approx(-1.2)


def test_pure_pursuit_stops_at_the_goal_and_slows_before_it():
    pp = PurePursuit()
    assert pp.command(np.array([[0.0, 0.0], [0.2, 0.05]]), final=True) == (0.0, 0.0)
    assert pp.command(np.array([[0.0, 0.0], [0.2, 0.05]]), final=False)[0] > 0.0
    v_near, _ = pp.command(np.array([[0.0, 0.0], [0.6, 0.0]]), final=True)
    v_far, _ = pp.command(np.array([[0.0, 0.0], [5.0, 0.0]]), final=True)
    assert 0.0 < v_near < v_far == pytest.approx(0.8)


def test_pure_pursuit_degenerate_paths():
    pp = PurePursuit()
    assert pp.command(np.zeros((0, 2))) == (0.0, 0.0)
    assert pp.command(np.array([[1.0, 1.0]])) == (0.0, 0.0)
    assert pp.command(np.array([[1.0, 1.0], [1.0, 1.0]])) == (0.0, 0.0)
    assert pp.command(np.array([[0.0, 0.0], [np.nan, 1.0]])) == (0.0, 0.0)
    with pytest.raises(UsageError):
        pp.command(np.zeros((3, 3)))
    with pytest.raises(UsageError):
        PurePursuit(lookahead_m=0.0)
    with pytest.raises(UsageError):
        PurePursuit(rotate_in_place_rad=4.0)


def test_closed_loop_follows_an_l_shaped_path_to_its_end():
    path_w = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 2.0]])  # 5 m with a left turn
    drive, pp = DiffDrive(), PurePursuit()
    pose, vel = Pose2D(0.0, 0.0, 0.0), (0.0, 0.0)
    deviation = 0.0
    for _ in range(400):
        command = pp.command(pose.to_local(path_w), final=True)
        if command == (0.0, 0.0) and vel == (0.0, 0.0):
            break
        pose, vel = drive.step(pose, vel, command, 0.1)
        p = np.array([pose.x, pose.y])
        deviation = max(
            deviation,
            min(
                abs(p[1]) if p[0] <= 3.0 else np.hypot(*(p - [3.0, 0.0])),
                abs(p[0] - 3.0) if 0.0 <= p[1] <= 2.0 else np.inf,
            ),
        )
    else:
        pytest.fail("the robot did not stop")
    assert math.hypot(pose.x - 3.0, pose.y - 2.0) <= pp.goal_tolerance_m
    assert deviation < 0.5  # it cut the corner a little, as pure pursuit does, but stayed near the path
