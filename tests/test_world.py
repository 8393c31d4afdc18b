"""The synthetic world: scene generation, rendering, ground truth and noise models."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from s2p2_edge.frame import LABEL_DRIVABLE, LABEL_OBSTACLE, LABEL_OTHER
from s2p2_edge.geometry import (
    FREE,
    OCCUPIED,
    Extrinsics,
    GridSpec,
    Intrinsics,
    Pose2D,
    camera_to_body,
    depth_to_point_cloud,
    estimate_ground_plane,
    pixels_to_points,
    points_to_pixels,
)
from s2p2_edge.world import (
    SCENE_KINDS,
    Box,
    Cylinder,
    DepthNoise,
    FloorRegion,
    LabelNoise,
    Renderer,
    RenderSettings,
    World,
    make_scene,
    perturb_labels,
    wander,
    world_to_camera,
)
from s2p2_edge.world.scenes import ANOMALY_HEIGHT_M

INTR = Intrinsics.from_fov(320, 224, math.radians(69.0))
MOUNT = Extrinsics(height=0.5, pitch=math.radians(10.0), roll=math.radians(1.5))
CLEAN = RenderSettings.clean()


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    return Renderer(INTR)


@pytest.fixture(scope="module")
def scenes():
    """For each kind, two worlds and a short drive through each."""
    out = {}
    for kind in SCENE_KINDS:
        runs = []
        for seed in (1, 2):
            rng = np.random.default_rng(seed)
            world = make_scene(kind, rng)
            runs.append((world, wander(world, rng, 90)[::30]))
        out[kind] = runs
    return out


def _frames(scenes, renderer, settings=CLEAN, kinds=SCENE_KINDS):
    for kind in kinds:
        for world, poses in scenes[kind]:
            for k, pose in enumerate(poses):
                yield kind, world, pose, renderer.render(world, pose, MOUNT, k, settings)


def _flat_world() -> World:
    ground = FloorRegion(0.0, 0.0, math.inf, math.inf, True, "concrete", (0.6, 0.6, 0.6), 1.0)
    return World("flat", (-20.0, -20.0, 20.0, 20.0), ground)


# --------------------------------------------------------------------------- scenes


@pytest.mark.parametrize("kind", SCENE_KINDS)
def test_scene_generation_is_deterministic_and_seeded(kind):
    a = make_scene(kind, np.random.default_rng(7))
    b = make_scene(kind, np.random.default_rng(7))
    c = make_scene(kind, np.random.default_rng(8))
    assert a == b
    assert a != c
    assert a.kind == kind and len(a.objects) >= 5 and any(r.drivable for r in a.regions)


def test_scenes_hold_what_the_kinds_promise():
    for seed in range(4):
        room = make_scene("indoor_room", seed)
        assert room.ceiling_height is not None
        walls = [o for o in room.objects if o.kind == "wall"]
        # Four walls of the room and four of the hall; any door splits its wall in two.
        assert len(walls) >= 9
        side = make_scene("sidewalk", seed)
        assert side.ceiling_height is None
        assert any(o.kind == "kerb" and 0.1 <= o.height <= 0.16 for o in side.objects)
        assert any(not r.drivable and r.texture == "road" for r in side.regions)
        for world in (side, make_scene("plaza", seed)):
            anomalies = [o for o in world.objects if o.kind == "anomaly"]
            assert anomalies, "outdoor scenes carry small road anomalies"
            assert all(ANOMALY_HEIGHT_M[0] <= o.height <= ANOMALY_HEIGHT_M[1] for o in anomalies)
            centres = np.array([[o.x, o.y] for o in anomalies])
            assert world.is_drivable(centres).all(), "anomalies lie on drivable ground"


def test_each_kind_renders_drivable_and_obstacle_pixels(scenes, renderer):
    fractions = {kind: [] for kind in SCENE_KINDS}
    for kind, _, _, out in _frames(scenes, renderer):
        fractions[kind].append([(out.label == LABEL_DRIVABLE).mean(), (out.label == LABEL_OBSTACLE).mean()])
    for kind, values in fractions.items():
        values = np.array(values)
        assert values[:, 0].mean() > 0.15, f"{kind}: too little drivable floor in view"
        assert values[:, 1].mean() > 0.05, f"{kind}: too few obstacle pixels in view"
        assert (values[:, 0] > 0.03).mean() >= 0.8, f"{kind}: frames without floor"


# --------------------------------------------------------------------------- rendering


def test_render_is_deterministic(scenes, renderer):
    world, poses = scenes["plaza"][0]
    a = renderer.render(world, poses[1], MOUNT, np.random.default_rng(3))
    b = renderer.render(world, poses[1], MOUNT, np.random.default_rng(3))
    c = renderer.render(world, poses[1], MOUNT, np.random.default_rng(4))
    for name in ("image", "depth", "label", "depth_true"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert not np.array_equal(a.image, c.image) and not np.array_equal(a.depth, c.depth)
    assert np.array_equal(a.label, c.label) and np.array_equal(a.depth_true, c.depth_true)


def test_culling_does_not_change_the_picture(scenes, renderer):
    reference = RenderSettings(vary_lighting=False, image_noise=None, depth_noise=None, cull=False)
    for kind in SCENE_KINDS:
        world, poses = scenes[kind][1]
        fast = renderer.render(world, poses[0], MOUNT, 0, CLEAN)
        slow = renderer.render(world, poses[0], MOUNT, 0, reference)
        assert np.array_equal(fast.label, slow.label), kind
        assert np.array_equal(fast.depth, slow.depth), kind


def test_outputs_are_finite_with_the_right_types(scenes, renderer):
    for kind, _, _, out in _frames(scenes, renderer, RenderSettings()):
        assert out.image.dtype == np.uint8 and out.image.shape == (224, 320, 3)
        assert out.depth.dtype == np.float32 and out.depth.shape == (224, 320)
        assert out.label.dtype == np.uint8 and set(np.unique(out.label)) <= {0, 1, 2}
        assert np.isfinite(out.depth).all() and np.isfinite(out.depth_true).all(), kind
        assert out.depth.min() >= 0.0 and out.depth.max() <= 10.0, kind


def test_drivable_pixels_back_project_onto_the_ground(scenes, renderer):
    """Noise-free depth of drivable pixels, back-projected with the true mount, lies on z = 0 (body)."""
    checked = 0
    for kind, _, _, out in _frames(scenes, renderer):
        cloud = depth_to_point_cloud(out.depth, INTR, mask=out.label == LABEL_DRIVABLE)
        z = camera_to_body(cloud.points, MOUNT)[:, 2]
        assert np.abs(z).max() < 0.01, kind
        checked += len(z)
    assert checked > 100000


def test_obstacle_pixels_land_in_occupied_cells(scenes, renderer):
    """Obstacle pixels' points fall in OCCUPIED cells of the frame's ground truth.

    Cells are OCCUPIED wherever a footprint overlaps them (touching counts) and
    a wall's surface point lies on its footprint's edge, so essentially every
    point should hit an OCCUPIED cell: we require 99.9 % (float32 rounding of a
    point lying exactly on a cell border may flip a few) and 100 % once the
    grid is dilated by one cell of slack.
    """
    grid = GridSpec.ahead()
    hits = total = 0
    for kind, world, pose, out in _frames(scenes, renderer):
        occ = world.truth(pose, MOUNT).occupancy(grid)
        assert occ.dtype == np.int8 and occ.shape == grid.shape
        assert set(np.unique(occ)) <= {FREE, OCCUPIED}
        cloud = depth_to_point_cloud(out.depth, INTR, mask=out.label == LABEL_OBSTACLE)
        rows, cols = grid.to_cells(cloud.in_projected_body(MOUNT))
        inside = grid.contains(rows, cols)
        if not inside.any():
            continue
        values = occ[rows[inside], cols[inside]]
        slack = cv2.dilate((occ == OCCUPIED).astype(np.uint8), np.ones((3, 3), np.uint8))
        assert slack[rows[inside], cols[inside]].all(), kind
        hits += int((values == OCCUPIED).sum())
        total += int(inside.sum())
    assert total > 50000
    assert hits / total >= 0.999


def test_non_drivable_ground_is_other_and_occupied():
    ground = FloorRegion(0.0, 0.0, math.inf, math.inf, False, "grass", (0.2, 0.5, 0.3), 0.3)
    path = FloorRegion(5.0, 0.0, 10.0, 2.0, True, "paving", (0.5, 0.5, 0.5), 0.24)
    world = World("test", (-5.0, -5.0, 15.0, 5.0), ground, (path,))
    out = Renderer(INTR).render(world, Pose2D(0.5, 0.0, 0.0), MOUNT, 0, CLEAN)
    assert (out.label == LABEL_DRIVABLE).mean() > 0.1 and (out.label == LABEL_OTHER).mean() > 0.3
    occ = world.occupancy(GridSpec.ahead(forward=4.0, side=3.0), Pose2D(0.5, 0.0, 0.0))
    assert occ[10, 30] == FREE  # 1 m ahead on the path
    assert occ[10, 2] == OCCUPIED  # 1 m ahead, 2.8 m to the right: grass


def test_low_anomaly_is_seen_as_obstacle(renderer):
    brick = Box(2.0, 0.0, 0.25, 0.15, 0.06, 0.3, (0.2, 0.3, 0.6), "anomaly")
    world = World("test", (-5.0, -5.0, 5.0, 5.0), _flat_world().ground, (), (brick,))
    out = renderer.render(world, Pose2D(0.0, 0.0, 0.0), MOUNT, 0, CLEAN)
    u, v, _ = (np.asarray(a) for a in world_to_camera_pixels(np.array([[2.0, 0.0, 0.03]])))
    assert out.label[int(round(v[0])), int(round(u[0]))] == LABEL_OBSTACLE
    assert 30 < (out.label == LABEL_OBSTACLE).sum() < 2000


def world_to_camera_pixels(points_w: np.ndarray, pose: Pose2D = Pose2D(0.0, 0.0, 0.0)):
    """(u, v, depth) of world points seen by the MOUNT camera on a robot at ``pose``."""
    return points_to_pixels(world_to_camera(points_w, pose, MOUNT), INTR)


def test_floor_texture_stays_fixed_in_the_world(renderer):
    """A floor point seen from two poses has the same colour; a screen-fixed texture would not."""
    ground = FloorRegion(0.0, 0.0, math.inf, math.inf, True, "tiles", (0.55, 0.6, 0.7), 0.4)
    world = World("test", (-20.0, -20.0, 20.0, 20.0), ground)
    a_pose, b_pose = Pose2D(0.0, 0.0, 0.0), Pose2D(0.37, 0.11, 0.15)
    a = renderer.render(world, a_pose, MOUNT, 0, CLEAN)
    b = renderer.render(world, b_pose, MOUNT, 0, CLEAN)
    # World points under B's pixels in the lower image, seen again by A.
    vv, uu = np.mgrid[150:224:3, 20:300:3]
    cloud_b = camera_to_body(pixels_to_points(uu.ravel(), vv.ravel(), b.depth[vv, uu].ravel(), INTR), MOUNT)
    world_pts = np.c_[b_pose.to_world(cloud_b[:, :2]), cloud_b[:, 2]]
    u, v, _ = world_to_camera_pixels(world_pts, a_pose)
    ua, va = np.rint(u).astype(int), np.rint(v).astype(int)
    ok = (ua >= 0) & (ua < INTR.width) & (va >= 0) & (va < INTR.height)
    assert ok.sum() > 500
    col_b = b.image[vv, uu].reshape(-1, 3)[ok].astype(int)
    col_a = a.image[va[ok], ua[ok]].astype(int)
    same = np.median(np.abs(col_a - col_b).sum(axis=1))
    shifted = np.median(np.abs(a.image[vv, uu].reshape(-1, 3)[ok].astype(int) - col_b).sum(axis=1))
    assert same <= 3, same
    assert shifted > 3 * max(same, 1), (same, shifted)


# --------------------------------------------------------------------------- depth noise


def test_depth_noise_grows_with_the_square_of_distance(renderer):
    noise = DepthNoise(hole_fraction=0.0)
    settings = RenderSettings(vary_lighting=False, image_noise=None, depth_noise=noise)
    world = _flat_world()
    errors = {1.0: [], 4.0: []}
    for seed in range(4):
        out = renderer.render(world, Pose2D(0.0, 0.0, 0.0), MOUNT, seed, settings)
        ok = out.depth > 0
        for z in errors:
            band = ok & (np.abs(out.depth_true - z) < 0.1 * z)
            errors[z].append((out.depth - out.depth_true)[band])
    std = {z: float(np.std(np.concatenate(e))) for z, e in errors.items()}
    assert std[4.0] > 8.0 * std[1.0]
    for z, s in std.items():  # the model: z^2 * subpixel / (f * baseline), plus 1 mm quantisation
        expected = math.sqrt(noise.sigma(z) ** 2 + 0.001**2 / 12.0)
        assert abs(s - expected) < 0.25 * expected, (z, s, expected)


def test_depth_has_the_d415_invalid_bands_holes_and_range_limit(scenes, renderer):
    noise = DepthNoise()
    settings = RenderSettings(depth_noise=noise)
    left, right = noise.left_band_px(INTR.width), noise.right_band_px(INTR.width)
    bottom = int(round(noise.bottom_band_fraction * INTR.height))
    assert left >= 2 and right >= 8 and bottom >= 5
    seen_far = False
    for kind, _, _, out in _frames(scenes, renderer, settings, kinds=("plaza", "sidewalk", "corridor")):
        assert (out.depth[:, :left] == 0).all() and (out.depth[:, -right:] == 0).all()
        assert (out.depth[-bottom:] == 0).all()
        assert (out.depth[:-bottom, left:-right] > 0).any()
        assert out.depth.max() <= 10.0
        assert (out.depth_true <= 10.0).all()
        holes = (out.depth == 0) & (out.depth_true > 0)
        holes[:, :left] = False
        holes[:, -right:] = False
        holes[-bottom:] = False
        assert 0.01 < holes.mean() < 0.25, (kind, holes.mean())
        seen_far |= bool((out.label != LABEL_OTHER).sum() > (out.depth_true > 0).sum())
    assert seen_far, "some surfaces beyond 10 m are in view (and have no depth)"


def test_depth_has_the_stereo_shadow_left_of_near_objects_and_a_wider_band_up_close():
    noise = DepthNoise(
        hole_fraction=0.0,
        big_hole_fraction=0.0,
        far_dropout=0.0,
        flying_fraction=0.0,
        right_band_fraction=0.0,
        bottom_band_fraction=0.0,
        left_band_fraction=0.0,
    )
    z = np.full((40, 320), 4.0, np.float32)
    z[:, 200:220] = 1.0  # a post 1 m away in front of a wall 4 m away
    out = noise.apply(z, np.random.default_rng(0))
    shadow = noise.disparity_px(1.0, 320) - noise.disparity_px(4.0, 320)  # about 10 px
    assert 8 < shadow < 12
    assert (out[:, 200 - int(shadow) + 1 : 200] == 0).all()  # hidden from the right imager
    assert (out[:, 200 - int(shadow) - 3 : 200 - int(shadow) - 1] > 0).all()
    assert (out[:, 200:220] > 0).all() and (out[:, 221:] > 0).all()  # nothing hidden right of it
    # The left edge: a surface at 1 m needs a match about 14 px further left than exists.
    near = noise.apply(np.full((10, 320), 1.0, np.float32), np.random.default_rng(0))
    far = noise.apply(np.full((10, 320), 5.0, np.float32), np.random.default_rng(0))
    band_near, band_far = int((near[0] == 0).sum()), int((far[0] == 0).sum())
    assert band_near > 3 * band_far and band_near == pytest.approx(noise.disparity_px(1.0, 320), abs=1.5)


def test_depth_has_flying_pixels_between_surfaces_and_glare_dropouts():
    noise = DepthNoise(
        hole_fraction=0.0,
        big_hole_fraction=0.0,
        far_dropout=0.0,
        stereo_occlusion=False,
        right_band_fraction=0.0,
        bottom_band_fraction=0.0,
        left_band_fraction=0.0,
        subpixel=0.0,
    )
    z = np.full((40, 320), 4.0, np.float32)
    z[:, 100:] = 2.0
    out = noise.apply(z, np.random.default_rng(1))
    between = (out > 2.05) & (out < 3.95)
    assert between[:, 98:102].mean() > 0.2 and not between[:, :97].any() and not between[:, 103:].any()
    image = np.full((40, 320, 3), 128, np.uint8)
    image[:, :50] = 255  # saturated
    image[:, 50:100] = 5  # dark
    out = noise.apply(z, np.random.default_rng(1), image=image)
    assert (out[:, :95] == 0).mean() > 0.5 and (out[:, 110:] == 0).mean() < 0.01


def test_ground_plane_is_recovered_from_noisy_frames(scenes, renderer):
    for kind in SCENE_KINDS:
        world, poses = scenes[kind][0]
        for k, mount in enumerate(
            [
                MOUNT,
                Extrinsics(height=0.46, pitch=math.radians(14.0), roll=math.radians(-1.0)),
                Extrinsics(height=0.54, pitch=math.radians(6.0), roll=math.radians(2.0)),
            ]
        ):
            out = renderer.render(world, poses[k % len(poses)], mount, k, RenderSettings())
            plane = estimate_ground_plane(out.depth, INTR, mask=out.label == LABEL_DRIVABLE)
            assert abs(plane.height - mount.height) < 0.02, kind
            assert abs(math.degrees(plane.pitch - mount.pitch)) < 1.0, kind
            assert abs(math.degrees(plane.roll - mount.roll)) < 1.0, kind


# --------------------------------------------------------------------------- world API


@pytest.mark.parametrize("kind", SCENE_KINDS)
def test_free_pose_sampling_and_collision_queries(kind):
    world = make_scene(kind, 3)
    rng = np.random.default_rng(0)
    poses = [world.sample_free_pose(rng, clearance=0.4) for _ in range(20)]
    xy = np.array([[p.x, p.y] for p in poses])
    assert world.is_free(xy, 0.4).all()
    assert (world.distance_to_objects(xy) > 0.4).all() and world.is_drivable(xy).all()
    assert not world.point_in_collision(xy).any()
    assert len({(round(p.x, 3), round(p.y, 3)) for p in poses}) == 20
    centres = np.array([[o.x, o.y] for o in world.objects])
    assert world.point_in_collision(centres).all()
    square = np.array([[0.4, 0.3], [-0.4, 0.3], [-0.4, -0.3], [0.4, -0.3]])
    assert not world.footprint_in_collision(poses[0], square * 0.5)
    obj = world.objects[-1]
    assert world.footprint_in_collision(Pose2D(obj.x, obj.y, 0.0), square)
    with pytest.raises(ValueError):
        world.sample_free_pose(rng, clearance=100.0)


def test_world_map_agrees_with_the_robot_grid():
    world = make_scene("plaza", 5)
    wmap = world.occupancy_map()
    assert wmap.data.dtype == np.int8 and wmap.resolution == 0.05
    x0, y0, x1, y1 = world.bounds
    assert wmap.origin[0] <= x0 and wmap.origin[1] <= y0
    assert wmap.grid.x_max >= x1 and wmap.grid.y_max >= y1
    assert 0.05 < (wmap.data == OCCUPIED).mean() < 0.8
    pose = world.sample_free_pose(np.random.default_rng(1), 0.5)
    grid = GridSpec.ahead(forward=6.0, side=3.0, resolution=0.05)
    local = world.occupancy(grid, pose)
    centres = pose.to_world(grid.all_centres().reshape(-1, 2))
    agree = (wmap.lookup(centres) == local.ravel()).mean()
    assert agree > 0.97  # the two grids are rotated against each other: they differ at edges only
    for obj in world.objects:  # every object is OCCUPIED in the world map
        assert wmap.lookup(np.array([[obj.x, obj.y]]))[0] == OCCUPIED


def test_wander_moves_smoothly_without_collision():
    world = make_scene("corridor", 4)
    poses = wander(world, np.random.default_rng(0), 200)
    xy = np.array([[p.x, p.y] for p in poses])
    steps = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    turns = np.abs((np.diff([p.theta for p in poses]) + np.pi) % (2 * np.pi) - np.pi)
    assert steps.max() <= 0.8 / 30 + 1e-9 and turns.max() <= 1.2 / 30 + 1e-9
    assert steps.sum() > 2.0, "the robot actually drives"
    assert world.is_free(xy, 0.3).all()


# --------------------------------------------------------------------------- label noise


@pytest.fixture(scope="module")
def labels(scenes, renderer):
    return [out.label for _, _, _, out in _frames(scenes, renderer)][::2]


def test_label_noise_strength_zero_is_an_equal_copy(labels):
    for label in labels:
        out = LabelNoise(strength=0.0).apply(label, 1)
        assert out is not label and np.array_equal(out, label) and out.dtype == np.uint8


def test_label_noise_is_deterministic_and_valid(labels):
    a = perturb_labels(labels[0], 0.6, 11)
    b = perturb_labels(labels[0], 0.6, np.random.default_rng(11))
    assert np.array_equal(a, b)
    assert not np.array_equal(a, perturb_labels(labels[0], 0.6, 12))
    assert a.dtype == np.uint8 and set(np.unique(a)) <= {0, 1, 2}
    with pytest.raises(ValueError):
        LabelNoise(strength=1.5)


def test_label_noise_disagreement_grows_with_strength(labels):
    strengths = [0.0, 0.25, 0.5, 0.75, 1.0]
    disagreement = [
        np.mean([(perturb_labels(label, s, seed) != label).mean() for label in labels for seed in range(3)])
        for s in strengths
    ]
    assert disagreement[0] == 0.0
    assert all(b > a for a, b in zip(disagreement, disagreement[1:])), disagreement
    assert disagreement[-1] > 0.02
    # All three error kinds appear at full strength.
    label = labels[0]
    noisy = [perturb_labels(label, 1.0, seed) for seed in range(5)]
    assert any(((n == LABEL_DRIVABLE) & (label != LABEL_DRIVABLE)).any() for n in noisy)  # dilation
    assert any(((n != LABEL_DRIVABLE) & (label == LABEL_DRIVABLE)).any() for n in noisy)  # erosion / blobs
    assert any(((n == LABEL_OBSTACLE) & (label == LABEL_DRIVABLE)).any() for n in noisy)  # spurious


def test_label_noise_misses_small_obstacles():
    label = np.ones((224, 320), dtype=np.uint8)
    for k in range(10):
        cv2.circle(label, (30 + 28 * k, 150), 5, LABEL_OBSTACLE, -1)
    blobs = lambda lab: cv2.connectedComponents((lab == LABEL_OBSTACLE).astype(np.uint8))[0] - 1  # noqa: E731
    noise = LabelNoise(strength=1.0, max_boundary_px=0.0, spurious_blobs=0.0)
    kept = [blobs(noise.apply(label, seed)) for seed in range(10)]
    assert np.mean(kept) < 8 and max(kept) <= 10


def test_cylinders_and_boxes_render_where_they_stand(renderer):
    """A post and a box straight ahead appear in the image column the projection says."""
    post = Cylinder(3.0, 0.8, 0.1, 1.0, (0.2, 0.2, 0.2), "post")
    box = Box(3.0, -0.8, 0.4, 0.4, 0.6, 0.7, (0.2, 0.6, 0.2), "furniture")
    world = World("test", (-5.0, -5.0, 5.0, 5.0), _flat_world().ground, (), (post, box))
    out = renderer.render(world, Pose2D(0.0, 0.0, 0.0), MOUNT, 0, CLEAN)
    u, v, z = world_to_camera_pixels(np.array([[3.0, 0.8, 0.5], [3.0, -0.8, 0.3]]))
    for k in range(2):
        r, c = int(round(v[k])), int(round(u[k]))
        assert out.label[r, c] == LABEL_OBSTACLE
        assert abs(out.depth[r, c] - z[k]) < 0.3  # the near surface is in front of the centre
