import json
import math

import cv2
import numpy as np
import pytest

from s2p2_edge import geometry as g


@pytest.fixture
def intr():
    return g.Intrinsics(width=320, height=224, fx=250.0, fy=251.0, cx=159.3, cy=111.8)


def test_pixel_point_pixel_round_trip(intr):
    rng = np.random.default_rng(0)
    u = rng.uniform(0, intr.width - 1, 1000)
    v = rng.uniform(0, intr.height - 1, 1000)
    z = rng.uniform(0.2, 10.0, 1000)
    pts = g.pixels_to_points(u, v, z, intr)
    u2, v2, z2 = g.points_to_pixels(pts, intr)
    np.testing.assert_allclose(u2, u, atol=1e-9)
    np.testing.assert_allclose(v2, v, atol=1e-9)
    np.testing.assert_allclose(z2, z, atol=1e-12)


def test_points_behind_camera_do_not_project(intr):
    u, v, _ = g.points_to_pixels(np.array([[0.1, 0.2, -1.0], [0.0, 0.0, 0.0]]), intr)
    assert np.all(np.isnan(u)) and np.all(np.isnan(v))


def test_depth_to_point_cloud_matches_pixels(intr):
    depth = np.full((intr.height, intr.width), 2.0, np.float32)
    depth[0, :] = 0.0  # no measurement
    depth[1, :] = 12.0  # beyond range
    cloud = g.depth_to_point_cloud(depth, intr)
    assert len(cloud) == (intr.height - 2) * intr.width
    u, v, z = g.points_to_pixels(cloud.points, intr)
    np.testing.assert_allclose(u, cloud.u, atol=1e-9)
    np.testing.assert_allclose(v, cloud.v, atol=1e-9)
    assert np.all(z == 2.0)


def test_depth_to_point_cloud_rejects_size_mismatch(intr):
    with pytest.raises(g.GeometryError, match="320x224"):
        g.depth_to_point_cloud(np.ones((10, 10), np.float32), intr)


def test_raw_depth_units_round_trip():
    raw = np.array([[0, 1, 1234, 9999, 10000, 10001, 65535]], np.uint16)
    depth = g.depth_from_raw(raw, 0.001, max_range=10.0)
    assert depth.dtype == np.float32
    np.testing.assert_array_equal(depth == 0, [[True, False, False, False, False, True, True]])
    np.testing.assert_array_equal(g.depth_to_raw(depth, 0.001), [[0, 1, 1234, 9999, 10000, 0, 0]])
    assert g.depth_to_raw(np.array([np.nan, -1.0, 70.0]), 0.001).tolist() == [0, 0, 0]


def test_valid_depth_handles_nan_and_range():
    d = np.array([np.nan, np.inf, -1.0, 0.0, 0.5, 10.0, 10.01])
    assert g.valid_depth(d, 10.0).tolist() == [False, False, False, False, True, True, False]


def test_level_camera_axes_map_to_body_axes():
    e = g.Extrinsics(height=0.5, pitch=0.0)
    # optical z (forward) -> body x, optical x (right) -> body -y, optical y (down) -> body -z
    pts = g.camera_to_body(np.array([[0, 0, 1.0], [1.0, 0, 0], [0, 1.0, 0]]), e)
    np.testing.assert_allclose(pts, [[1, 0, 0.5], [0, -1, 0.5], [0, 0, -0.5]], atol=1e-12)


def test_positive_pitch_looks_down_and_roll_tilts_right_side_down():
    e = g.Extrinsics(height=0.5, pitch=math.radians(30))
    forward = g.camera_to_body(np.array([[0, 0, 1.0]]), e)[0] - e.translation
    assert forward[2] < 0 and math.isclose(math.atan2(-forward[2], forward[0]), math.radians(30))
    r = g.Extrinsics(height=0.5, pitch=0.0, roll=math.radians(10))
    right = g.camera_to_body(np.array([[1.0, 0, 0]]), r)[0] - r.translation
    assert right[1] < 0 and right[2] < 0  # the camera's right side points down


def test_camera_body_round_trip_and_rotation_is_proper():
    e = g.Extrinsics(height=0.52, pitch=0.2, roll=-0.03, yaw=0.1, x=0.3, y=-0.05)
    rot = e.rotation
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    assert math.isclose(np.linalg.det(rot), 1.0)
    pts = np.random.default_rng(1).normal(size=(100, 3))
    np.testing.assert_allclose(g.body_to_camera(g.camera_to_body(pts, e), e), pts, atol=1e-12)


def test_ground_point_projects_into_image_and_back(intr):
    e = g.Extrinsics(height=0.5, pitch=math.radians(10), roll=math.radians(1))
    ground = g.projected_to_body(np.array([[2.0, 0.3], [4.0, -1.0], [1.5, 0.0]]))
    u, v, z = g.project_body_points(ground, e, intr)
    assert np.all(g.in_image(u, v, intr))
    back = g.camera_to_body(g.pixels_to_points(u, v, z, intr), e)
    np.testing.assert_allclose(back, ground, atol=1e-9)


def test_intrinsics_scaling_keeps_rays(intr):
    small = intr.scaled(160, 112)
    # the same ray through the centre of full-res pixel (u, v) passes through the scaled pixel centre
    u, v = 100.0, 50.0
    us, vs = (u + 0.5) * 0.5 - 0.5, (v + 0.5) * 0.5 - 0.5
    a = g.pixels_to_points(u, v, 1.0, intr)
    b = g.pixels_to_points(us, vs, 1.0, small)
    np.testing.assert_allclose(a, b, atol=1e-12)
    assert math.isclose(small.horizontal_fov, intr.horizontal_fov, rel_tol=1e-3)


def test_intrinsics_json_and_bad_input(tmp_path, intr):
    f = tmp_path / "camera.json"
    f.write_text(json.dumps(intr.to_dict()))
    assert g.Intrinsics.from_json(f) == intr
    f.write_text("{not json")
    with pytest.raises(g.GeometryError, match="not valid JSON"):
        g.Intrinsics.from_json(f)
    f.write_text(json.dumps({"width": 10, "height": 10, "fx": 1}))
    with pytest.raises(g.GeometryError, match="lack the key"):
        g.Intrinsics.from_json(f)
    with pytest.raises(g.GeometryError):
        g.Intrinsics(10, 10, -1.0, 1.0, 5, 5)


def test_pose2d_round_trip_and_compose():
    p = g.Pose2D(1.0, -2.0, 0.7)
    pts = np.random.default_rng(2).normal(size=(50, 2))
    np.testing.assert_allclose(p.to_local(p.to_world(pts)), pts, atol=1e-12)
    q = g.Pose2D(0.5, 0.2, -0.3)
    composed = p.compose(q)
    back = p.relative(composed)
    np.testing.assert_allclose([back.x, back.y, back.theta], [q.x, q.y, q.theta], atol=1e-12)


def test_grid_cells_round_trip():
    grid = g.GridSpec.ahead(forward=10.0, side=5.0, resolution=0.1)
    assert grid.shape == (100, 100) and grid.x_min == 0.0 and grid.y_min == -5.0
    rows, cols = np.meshgrid(np.arange(grid.rows), np.arange(grid.cols), indexing="ij")
    r2, c2 = grid.to_cells(grid.cell_centres(rows, cols))
    assert np.array_equal(r2, rows) and np.array_equal(c2, cols)
    assert not grid.contains(*grid.to_cells(np.array([[-0.01, 0.0]])))[0]


def _plane_depth(intr, extr, noise=0.0, seed=0):
    """Exact depth image of a flat floor for a camera mounted at ``extr``."""
    rays_b = intr.rays() @ extr.rotation.T  # ray directions in the body frame (for unit depth)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -extr.height / rays_b[..., 2]
    depth = np.where((t > 0) & (t <= 10.0), t, 0.0)
    if noise:
        depth = depth + np.random.default_rng(seed).normal(0, noise, depth.shape) * depth**2
    return depth.astype(np.float32)


@pytest.mark.parametrize("height,pitch_deg,roll_deg", [(0.50, 8.0, 0.0), (0.47, 14.0, 1.5), (0.58, 5.0, -2.0)])
def test_ground_plane_recovers_extrinsics(intr, height, pitch_deg, roll_deg):
    extr = g.Extrinsics(height=height, pitch=math.radians(pitch_deg), roll=math.radians(roll_deg))
    depth = _plane_depth(intr, extr, noise=0.004)
    # an obstacle in the lower image half must not pull the plane
    depth[120:224, 140:200] = 1.2
    plane = g.estimate_ground_plane(depth, intr)
    assert abs(plane.height - height) < 0.02
    assert abs(math.degrees(plane.pitch) - pitch_deg) < 1.0
    assert abs(math.degrees(plane.roll) - roll_deg) < 1.0
    fitted = plane.to_extrinsics()
    np.testing.assert_allclose(g.ground_normal_from_extrinsics(fitted), plane.normal, atol=1e-9)


def test_ground_plane_needs_points(intr):
    with pytest.raises(g.GeometryError, match="too few"):
        g.estimate_ground_plane(np.zeros((intr.height, intr.width), np.float32), intr)


def _gmrpd_frame(root, name):
    depth = g.depth_from_raw(cv2.imread(str(root / "depth_u16" / f"{name}.png"), cv2.IMREAD_UNCHANGED))
    label = cv2.imread(str(root / "label" / f"{name}.png"), cv2.IMREAD_UNCHANGED)
    return depth, label


@pytest.mark.parametrize("name", ["example01", "example02", "example03"])
def test_ground_plane_on_real_frames(gmrpd, name):
    intr = g.Intrinsics.from_json(gmrpd / "camera.json")
    depth, label = _gmrpd_frame(gmrpd, name)
    for mask in (None, label == 1):
        plane = g.estimate_ground_plane(depth, intr, mask=mask)
        assert 0.45 <= plane.height <= 0.60, plane
        assert 3.0 <= math.degrees(plane.pitch) <= 16.0
        assert plane.rms_residual < 0.02
        # the labelled drivable pixels lie on the fitted plane (median within 3 cm)
        cloud = g.depth_to_point_cloud(depth, intr, mask=label == 1)
        assert np.median(np.abs(plane.signed_height(cloud.points))) < 0.03


def test_register_depth_reprojects_into_the_colour_camera():
    colour = g.Intrinsics(width=320, height=224, fx=250.0, fy=250.0, cx=159.5, cy=111.5)
    depth_cam = colour.scaled(160, 112)  # lower resolution: registration must upsample without holes
    mount = g.Extrinsics(height=0.5, pitch=math.radians(12))
    colour_mount = g.Extrinsics(height=0.5, pitch=math.radians(12), y=-0.015)  # 15 mm to the right
    depth = _plane_depth(depth_cam, mount)
    registered = g.register_depth(depth, depth_cam, colour, np.eye(3), np.array([-0.015, 0.0, 0.0]))
    expected = _plane_depth(colour, colour_mount)
    both = (registered > 0) & (expected > 0)
    assert both.sum() > 0.95 * (expected > 0).sum()  # (almost) every floor pixel gets a depth
    rel = np.abs(registered[both] - expected[both]) / expected[both]
    assert np.median(rel) < 0.01 and np.percentile(rel, 99) < 0.05
    # an identity registration at equal resolution changes nothing
    same = g.register_depth(expected, colour, colour, np.eye(3), np.zeros(3))
    np.testing.assert_allclose(same, expected, rtol=1e-6)


def test_ground_under_pixels_matches_projection(intr):
    extr = g.Extrinsics(height=0.5, pitch=math.radians(10), roll=math.radians(1), x=0.2)
    points, depth = g.ground_under_pixels(intr, extr)
    assert points.shape == (intr.height, intr.width, 2)
    hit = depth > 0
    assert hit[-1].all() and not hit[0].any()  # the bottom row sees the floor, the top row the horizon
    body = g.projected_to_body(points[hit])
    u, v, z = g.project_body_points(body, extr, intr)
    vv, uu = np.nonzero(hit)
    np.testing.assert_allclose(u, uu, atol=1e-6)
    np.testing.assert_allclose(v, vv, atol=1e-6)
    np.testing.assert_allclose(z, depth[hit], rtol=1e-5)
    np.testing.assert_allclose(depth, _plane_depth(intr, extr), rtol=1e-5)


def test_projection_matrix_matches_project_body_points(intr):
    extr = g.Extrinsics(height=0.52, pitch=math.radians(9), roll=math.radians(-1), yaw=0.02, x=0.3)
    pts = np.array([[2.0, 0.5, 0.0], [5.0, -1.0, 0.3], [1.2, 0.0, 0.0]])
    u, v, z = g.project_body_points(pts, extr, intr)
    hom = g.projection_matrix(intr, extr) @ np.hstack([pts, np.ones((3, 1))]).T
    np.testing.assert_allclose(hom[0] / hom[2], u, atol=1e-9)
    np.testing.assert_allclose(hom[1] / hom[2], v, atol=1e-9)
    np.testing.assert_allclose(hom[2], z, atol=1e-9)


def test_height_above_ground_of_the_floor_and_of_a_box(intr):
    """Every pixel's ground depth puts it at height 0; a surface 0.4 m nearer along the ray stands above it."""
    mount = g.Extrinsics(height=0.52, pitch=math.radians(10.0), roll=math.radians(1.0))
    _, ground_depth = g.ground_under_pixels(intr, mount)
    seen = ground_depth > 0
    height = g.height_above_ground(ground_depth, intr, mount)
    assert np.abs(height[seen]).max() < 1e-6 and not height[~seen].any()
    nearer = np.where(seen, np.maximum(ground_depth - 0.4, 0.0), 0.0)
    raised = g.height_above_ground(nearer, intr, mount)
    ok = nearer > 0
    assert (raised[ok] > 0).all()
    points = g.camera_to_body(g.depth_to_point_cloud(nearer, intr).points, mount)
    np.testing.assert_allclose(raised[ok], points[:, 2], atol=1e-5)
    with pytest.raises(g.GeometryError, match="shape"):
        g.height_above_ground(nearer[:-1], intr, mount)
