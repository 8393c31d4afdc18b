"""S2P2 losses: PPG guiding losses and the best-fit regression plane losses L_ER / L_IR."""

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from s2p2_edge_train.losses import (  # noqa: E402
    LAMBDA_ER,
    LAMBDA_IR,
    e3rs_loss,
    fit_plane,
    i3rs_loss,
    node_l2_loss,
    node_plane_loss,
    path_ce_loss,
    path_clearance_loss,
    plane_fit_coefficients,
    plane_fit_loss,
    project_nodes,
    sample_at_nodes,
    sample_clearance,
    sample_path,
)
from s2p2_edge.geometry import OCCUPIED, GridSpec  # noqa: E402
from s2p2_edge.ppg.costmap import Costmap  # noqa: E402

H, W = 64, 96


# --------------------------------------------------------------------------- a pinhole camera


def camera(height_m=0.5, pitch_deg=12.0, roll_deg=0.0, f=80.0):
    """K (3x3), the body->camera rotation R (3x3) and the camera centre in the body frame.

    Body: x forward, y left, z up; camera optical: x right, y down, z forward. Pitch
    tilts the view down, roll rotates about the optical axis.
    """
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1.0]])
    level = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0]], dtype=float)
    a, r = math.radians(pitch_deg), math.radians(roll_deg)
    pitch = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    roll = np.array([[math.cos(r), -math.sin(r), 0], [math.sin(r), math.cos(r), 0], [0, 0, 1]])
    R = roll @ pitch @ level
    return K, R, np.array([0.0, 0.0, height_m])


def projection(K, R, centre):
    """P (3x4) with [u w, v w, w] = P @ [x, y, z, 1] for body points."""
    return K @ np.hstack([R, (-R @ centre)[:, None]])


def ground_inverse_depth(K, R, centre):
    """Inverse depth (H, W) of the ground plane z = 0 seen by the camera; 0 above the horizon."""
    vv, uu = np.mgrid[0:H, 0:W].astype(float)
    rays = np.linalg.inv(K) @ np.stack([uu.ravel(), vv.ravel(), np.ones(H * W)])  # z_c = 1
    down = R @ np.array([0.0, 0.0, -1.0])  # gravity in camera
    inv = (down @ rays) / centre[2]  # 1 / z_c on the ground
    return np.clip(inv, 0.0, None).reshape(H, W)


def scene(roll_deg=0.0, box=False):
    """A ground-plane scene: (inv_depth, valid, path weights), each (1, 1, H, W) float64/bool.

    The path is a band on the ground in the lower image; ``box`` puts an obstacle (depth x 0.6)
    in the middle of it.
    """
    K, R, c = camera(roll_deg=roll_deg)
    inv = ground_inverse_depth(K, R, c)
    valid = inv > 0.05  # ground closer than 20 m
    weights = np.zeros((H, W))
    weights[40:, 30:66] = 0.9
    weights[40:, 40:56] = 1.0
    if box:
        inv = inv.copy()
        inv[44:54, 42:54] /= 0.6
    t = lambda a, dt=torch.float64: torch.tensor(a, dtype=dt)[None, None]  # noqa: E731
    return t(inv), t(valid, torch.bool), t(weights)


def oracle_plane(u, v, z, w):
    """Weighted least squares with numpy on sqrt(w)-scaled rows: coefficients and weighted MSE."""
    X = np.stack([np.ones_like(u), u, v], axis=1)
    sw = np.sqrt(w)
    coeffs = np.linalg.lstsq(X * sw[:, None], z * sw, rcond=None)[0]
    r = z - X @ coeffs
    return coeffs, float((w * r**2).sum() / w.sum())


# --------------------------------------------------------------------------- L_ER


def test_fit_plane_matches_numpy_oracle():
    torch.manual_seed(0)
    B, N = 3, 200
    u, v = torch.rand(B, N, dtype=torch.float64) * 2 - 1, torch.rand(B, N, dtype=torch.float64) * 2 - 1
    z = 0.5 + 0.3 * u - 0.7 * v + 0.05 * torch.randn(B, N, dtype=torch.float64)
    w = torch.rand(B, N, dtype=torch.float64)
    w[:, :50] = 0.0
    for ridge, tol in ((0.0, 1e-10), (1e-6, 1e-5)):
        coeffs, mse = fit_plane(u, v, z, w, ridge=ridge)
        for b in range(B):
            want_c, want_mse = oracle_plane(u[b].numpy(), v[b].numpy(), z[b].numpy(), w[b].numpy())
            np.testing.assert_allclose(coeffs[b].numpy(), want_c, rtol=tol, atol=tol)
            assert mse[b].item() == pytest.approx(want_mse, rel=tol)


def test_image_plane_fit_matches_oracle_on_normalised_pixels():
    torch.manual_seed(1)
    inv = torch.rand(2, 1, 8, 12, dtype=torch.float64)
    weights = torch.rand(2, 1, 8, 12, dtype=torch.float64)
    valid = torch.rand(2, 1, 8, 12) > 0.3
    coeffs = plane_fit_coefficients(inv, weights, valid, ridge=0.0)
    loss = plane_fit_loss(inv, weights, valid, ridge=0.0)
    vv, uu = np.mgrid[0:8, 0:12].astype(float)
    un, vn = 2 * uu / 11 - 1, 2 * vv / 7 - 1
    for b in range(2):
        m = valid[b, 0].numpy()
        want_c, want_mse = oracle_plane(un[m], vn[m], inv[b, 0].numpy()[m], weights[b, 0].numpy()[m])
        np.testing.assert_allclose(coeffs[b].numpy(), want_c, rtol=1e-9, atol=1e-10)
        assert loss[b].item() == pytest.approx(want_mse, rel=1e-9)


@pytest.mark.parametrize("roll_deg", [0.0, 8.0])
def test_ground_plane_path_scores_zero_and_box_scores_higher(roll_deg):
    inv, valid, weights = scene(roll_deg)
    on_plane = plane_fit_loss(inv, weights, valid).item()
    inv_box, _, _ = scene(roll_deg, box=True)
    off_plane = plane_fit_loss(inv_box, weights, valid).item()
    assert on_plane < 1e-10  # ~0 up to the 1e-6 relative ridge
    assert off_plane > 1e-3  # inverse depth is O(0.1 - 1) 1/m; the box adds O(0.5)
    # and in float32, as training runs
    on32 = plane_fit_loss(inv.float(), weights.float(), valid).item()
    off32 = plane_fit_loss(inv_box.float(), weights.float(), valid).item()
    assert on32 < 1e-8 and off32 == pytest.approx(off_plane, rel=1e-3)


def test_plane_family_of_the_paper_is_the_fitted_plane():
    """c0 + c1 u + c2 v rewritten as a0 + a1(-u sin phi + v cos phi) reproduces the fit."""
    inv, valid, weights = scene(roll_deg=8.0)
    c0, c1, c2 = plane_fit_coefficients(inv, weights, valid)[0].tolist()
    a0, a1, phi = c0, math.hypot(c1, c2), math.atan2(-c1, c2)
    for u, v in ((-0.3, 0.4), (0.7, 0.9)):
        assert a0 + a1 * (-u * math.sin(phi) + v * math.cos(phi)) == pytest.approx(c0 + c1 * u + c2 * v)
    assert abs(c1) > 1e-3  # the roll shows up as a u-slope


def test_invalid_depth_pixels_are_ignored():
    inv, valid, weights = scene(box=True)
    base = plane_fit_loss(inv, weights, valid)
    torch.manual_seed(0)
    changed = inv.clone()
    holes = ~valid
    changed[holes] = torch.rand(int(holes.sum()), dtype=torch.float64) * 50
    changed[0, 0, 0, :5] = float("inf")
    changed[0, 0, 1, :5] = float("nan")
    more_weight = weights.clone()
    more_weight[holes] = 1.0
    assert holes[0, 0, :2, :5].all()
    assert torch.equal(plane_fit_loss(changed, weights, valid), base)
    assert torch.equal(plane_fit_loss(changed, more_weight, valid), base)
    # whereas making those pixels valid does change it
    assert not torch.allclose(plane_fit_loss(inv, more_weight, torch.ones_like(valid)), base)


def test_er_gradient_flows_to_the_path_probability():
    inv, valid, weights = scene(box=True)
    logits = torch.stack([torch.zeros_like(weights[:, 0]), 4 * weights[:, 0] - 2], dim=1).float()
    logits.requires_grad_(True)
    prob = torch.softmax(logits, dim=1)[:, 1:2]
    plane_fit_loss(inv.float(), prob, valid).sum().backward()
    g = logits.grad[:, 1]
    assert torch.isfinite(logits.grad).all() and g.abs().sum() > 0
    assert g[0, 44:54, 42:54].mean() > 0  # more path weight on the box raises L_ER
    assert g[0, 56:, 40:56].mean() < 0  # more on the ground plane lowers it
    assert torch.equal(g[~valid[:, 0]], torch.zeros_like(g[~valid[:, 0]]))


def test_no_weight_gives_zero_loss():
    inv, valid, weights = scene()
    loss = plane_fit_loss(inv, torch.zeros_like(weights), valid)
    assert torch.isfinite(loss).all() and loss.item() == 0.0


# --------------------------------------------------------------------------- L_IR


def _ground_P(batch=1, roll_deg=0.0):
    K, R, c = camera(roll_deg=roll_deg)
    return torch.tensor(projection(K, R, c)).expand(batch, 3, 4)


def _straight_nodes(y=0.0, n=25):
    x = torch.linspace(1.2, 4.0, n, dtype=torch.float64)
    return torch.stack([x, torch.full_like(x, y)], dim=-1)[None]


def test_project_nodes_applies_P():
    torch.manual_seed(0)
    P = torch.randn(2, 3, 4, dtype=torch.float64)
    P[:, 2, 3] = 5.0
    nodes = torch.randn(2, 6, 2, dtype=torch.float64)
    u, v, front = project_nodes(nodes, P)
    for b in range(2):
        for i in range(6):
            hom = P[b].numpy() @ np.array([nodes[b, i, 0].item(), nodes[b, i, 1].item(), 0.0, 1.0])
            if hom[2] > 1e-6:
                assert front[b, i] and u[b, i].item() == pytest.approx(hom[0] / hom[2])
                assert v[b, i].item() == pytest.approx(hom[1] / hom[2])
            else:
                assert not front[b, i]


def test_ir_matches_oracle_at_pixel_centres():
    """With P mapping nodes to exact pixel centres, L_IR is the plane fit over those pixels' values."""
    torch.manual_seed(0)
    inv = torch.rand(1, 1, H, W, dtype=torch.float64) + 0.2
    valid = torch.ones(1, 1, H, W, dtype=torch.bool)
    P = torch.tensor([[[2.0, 0, 0, 3.0], [0, 1.0, 0, 5.0], [0, 0, 0, 1.0]]], dtype=torch.float64)  # u=2x+3, v=y+5
    xs = torch.randint(0, 40, (25,)).double()
    ys = torch.randint(0, 50, (25,)).double()
    nodes = torch.stack([xs, ys], dim=-1)[None]
    loss = node_plane_loss(nodes, inv, valid, P, ridge=0.0)
    u, v = (2 * xs + 3).long().numpy(), (ys + 5).long().numpy()
    z = inv[0, 0].numpy()[v, u]
    _, want = oracle_plane(2 * u / (W - 1) - 1.0, 2 * v / (H - 1) - 1.0, z, np.ones(25))
    assert loss.item() == pytest.approx(want, rel=1e-8)


def test_ir_sampling_averages_only_valid_neighbours():
    """A node halfway between a valid and an invalid pixel takes the valid value at half weight."""
    inv = torch.full((1, 1, H, W), 0.5, dtype=torch.float64)
    inv[0, 0, 10, 21] = 0.8
    valid = torch.ones(1, 1, H, W, dtype=torch.bool)
    valid[0, 0, 10, 20] = False
    inv[0, 0, 10, 20] = 123.0  # must not leak in
    P = torch.tensor([[[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 0, 1.0]]], dtype=torch.float64)  # u=x, v=y
    nodes = torch.tensor([[[20.5, 10.0], [30.0, 40.0]]], dtype=torch.float64)
    _, _, z, weight = sample_at_nodes(nodes, inv, valid, P)
    assert z[0, 0].item() == pytest.approx(0.8) and weight[0, 0].item() == pytest.approx(0.5)
    assert z[0, 1].item() == pytest.approx(0.5) and weight[0, 1].item() == pytest.approx(1.0)


def test_ir_ground_nodes_score_zero_and_nodes_through_an_obstacle_higher():
    inv, valid, _ = scene()
    P = _ground_P()
    nodes = _straight_nodes()
    assert node_plane_loss(nodes, inv, valid, P).item() < 1e-10
    # an obstacle in front: its pixels are nearer than the ground behind them
    u, v, _ = project_nodes(nodes, P)
    inv_obstacle = inv.clone()
    inv_obstacle[0, 0, int(v[0, 12]) - 6 : int(v[0, 12]) + 1, :] = 1.0 / 1.5  # a 1.5 m wall strip
    assert node_plane_loss(nodes, inv_obstacle, valid, P).item() > 1e-3


def test_ir_ignores_nodes_off_image_behind_camera_and_on_holes():
    inv, valid, _ = scene(box=True)
    P = _ground_P()
    good = _straight_nodes(y=0.1, n=15)
    base = node_plane_loss(good, inv, valid, P)
    assert base.item() > 1e-4  # the box makes it non-trivial

    hole_node = torch.tensor([[[2.0, -0.8]]], dtype=torch.float64)
    u, v, _ = project_nodes(hole_node, P)
    holes = valid.clone()
    holes[0, 0, int(v) - 3 : int(v) + 4, int(u) - 3 : int(u) + 4] = False
    others = torch.tensor([[[1.5, 30.0], [-2.0, 0.5], [0.1, 0.0]]], dtype=torch.float64)  # off-image, behind, below
    for junk in (others, others * 1.7):
        nodes = torch.cat([good, hole_node, junk], dim=1)
        got = node_plane_loss(nodes, inv, holes, P)
        assert got.item() == pytest.approx(base.item(), rel=1e-9)
        assert torch.isfinite(got).all()
    # the hole node would count on valid depth
    assert node_plane_loss(torch.cat([good, hole_node], dim=1), inv, valid, P).item() != pytest.approx(base.item())


def test_ir_gradient_flows_to_node_positions():
    inv, valid, _ = scene(box=True)
    P = _ground_P()
    nodes = _straight_nodes(y=0.05).clone().requires_grad_(True)
    node_plane_loss(nodes, inv, valid, P).sum().backward()
    assert torch.isfinite(nodes.grad).all()
    assert nodes.grad.abs().sum() > 0
    # float32, batch 2, through the total loss
    nodes32 = _straight_nodes(y=0.05).float().repeat(2, 1, 1).requires_grad_(True)
    total, parts = i3rs_loss(
        nodes32,
        torch.zeros_like(nodes32),
        inv.float().repeat(2, 1, 1, 1),
        valid.repeat(2, 1, 1, 1),
        _ground_P(2).float(),
    )
    total.backward()
    assert torch.isfinite(nodes32.grad).all() and parts["ir"].item() > 0


# --------------------------------------------------------------------------- L_EP, L_IP and totals


def test_ep_is_cross_entropy():
    torch.manual_seed(0)
    logits = torch.randn(2, 2, 4, 6)
    target = torch.randint(0, 2, (2, 4, 6))
    logp = torch.log_softmax(logits, dim=1)
    manual = -logp.gather(1, target[:, None]).mean()
    assert path_ce_loss(logits, target).item() == pytest.approx(manual.item(), rel=1e-6)


def test_ip_is_mean_euclidean_distance_by_hand():
    pred = torch.tensor([[[0.0, 0.0], [1.0, 1.0]], [[2.0, 0.0], [0.0, -1.0]]])
    target = torch.tensor([[[3.0, 4.0], [1.0, 1.0]], [[2.0, 1.0], [1.0, 0.0]]])
    hand = (5.0 + 0.0 + 1.0 + math.sqrt(2.0)) / 4
    assert node_l2_loss(pred, target).item() == pytest.approx(hand, rel=1e-6)
    with pytest.raises(ValueError):
        node_l2_loss(pred, target[:, :1])


def test_totals_use_the_papers_lambdas():
    assert (LAMBDA_ER, LAMBDA_IR) == (0.10, 0.15)
    torch.manual_seed(0)
    inv, valid, weights = scene(box=True)
    logits = torch.randn(1, 2, H, W)
    target = (weights[:, 0] > 0).long()
    total, parts = e3rs_loss(logits, target, inv.float(), valid)
    assert parts["ep"].item() == pytest.approx(F.cross_entropy(logits, target).item(), rel=1e-6)
    assert parts["er"].item() > 0
    assert total.item() == pytest.approx(parts["ep"].item() + 0.10 * parts["er"].item(), rel=1e-6)
    # L_ER inside e3rs_loss is soft: it sends a gradient to the logits
    logits_g = logits.clone().requires_grad_(True)
    e3rs_loss(logits_g, target, inv.float(), valid)[1]["er"].backward()
    assert torch.isfinite(logits_g.grad).all() and logits_g.grad.abs().sum() > 0
    total2, parts2 = e3rs_loss(logits, target, inv.float(), valid, lambda_er=1.0)
    assert total2.item() == pytest.approx(parts2["ep"].item() + parts2["er"].item(), rel=1e-6)

    nodes = _straight_nodes(y=0.1).float()
    target_nodes = nodes + 0.3
    total, parts = i3rs_loss(nodes, target_nodes, inv.float(), valid, _ground_P().float())
    assert parts["ip"].item() == pytest.approx(0.3 * math.sqrt(2), rel=1e-5)
    assert total.item() == pytest.approx(parts["ip"].item() + 0.15 * parts["ir"].item(), rel=1e-6)


def test_shape_errors_are_clear():
    inv, valid, weights = scene()
    with pytest.raises(ValueError, match="inv_depth"):
        plane_fit_loss(inv[:, 0], weights[:, 0], valid[:, 0])
    with pytest.raises(ValueError, match="must match"):
        plane_fit_loss(inv, weights[..., :10], valid)
    with pytest.raises(ValueError, match=r"\(B, 3, 4\)"):
        node_plane_loss(_straight_nodes(), inv, valid, torch.zeros(1, 3, 3, dtype=torch.float64))


# --------------------------------------------------------------------------- L_IC, the clearance term


def _block_ahead():
    """A 10 x 10 m grid with an (inflated) obstacle 3-4 m ahead across y in [-0.5, 0.5]."""
    grid = GridSpec.ahead(10.0, 5.0, 0.1)
    cells = np.zeros(grid.shape, np.int8)
    cells[30:40, 45:55] = OCCUPIED
    clearance = torch.from_numpy(Costmap(grid, cells).clearance())[None, None].double()
    return clearance, torch.tensor([[grid.x_min, grid.y_min, grid.resolution]], dtype=torch.float64)


def _line(y_mid, n=25, length=6.0):
    """A path to (length, 0) that bends out to y_mid halfway."""
    x = torch.linspace(length / n, length, n, dtype=torch.float64)
    y = y_mid * (1 - (2 * x / length - 1).abs())
    return torch.stack([x, y], dim=-1)[None]


def test_clearance_is_signed_distance_to_the_occupied_cells():
    clearance, grid = _block_ahead()
    at = sample_clearance(
        torch.tensor([[[3.5, 0.0], [2.0, 0.0], [3.5, 1.5], [12.0, 0.0]]], dtype=torch.float64), clearance, grid
    )[0]
    assert at[0] == pytest.approx(-0.5, abs=0.06)  # the block's middle: 0.5 m from its edge, inside
    assert at[1] == pytest.approx(1.0, abs=0.06) and at[2] == pytest.approx(1.0, abs=0.06)
    assert at[3] == pytest.approx(float(clearance[0, 0, -1, 50]), abs=1e-6)  # off the grid: its border
    pts = sample_path(_line(0.0, n=2, length=2.0), per_segment=2)[0]
    assert torch.allclose(pts, torch.tensor([[0.5, 0.0], [1.0, 0.0], [1.5, 0.0], [2.0, 0.0]], dtype=torch.float64))


def test_a_path_through_an_obstacle_pays_and_is_pushed_out_one_way():
    clearance, grid = _block_ahead()
    label = _line(1.5)  # the teacher goes round on the left
    assert path_clearance_loss(label, label, clearance, grid, 0.2).item() == 0.0
    straight = _line(0.0).requires_grad_(True)
    loss = path_clearance_loss(straight, label, clearance, grid, 0.2)
    assert loss.item() > 0.05
    loss.sum().backward()
    inside = (straight.detach()[0, :, 0] > 3.0) & (straight.detach()[0, :, 0] < 4.0)
    assert (straight.grad[0, inside, 0].abs() + straight.grad[0, inside, 1].abs()).min() > 0
    # one step down the gradient makes the path clearer of the block
    step = (straight - 0.5 * straight.grad / straight.grad.norm()).detach()
    assert path_clearance_loss(step, label, clearance, grid, 0.2).item() < loss.item()
    # a path well clear pays nothing, whichever side; the label's own clearance caps what is asked
    assert path_clearance_loss(_line(-1.5), label, clearance, grid, 0.2).item() == 0.0
    assert path_clearance_loss(straight.detach(), straight.detach(), clearance, grid, 0.2).item() == 0.0


def test_the_clearance_term_is_added_to_l_i_only_when_asked():
    inv, valid, _ = scene()
    clearance, grid = _block_ahead()
    nodes, label = _line(0.0), _line(1.5)
    P = _ground_P()
    plain, terms = i3rs_loss(nodes, label, inv, valid, P)
    assert "ic" not in terms
    total, terms = i3rs_loss(
        nodes, label, inv, valid, P, clearance={"clearance": clearance, "grid": grid, "weight": 2.0, "margin_m": 0.2}
    )
    assert terms["ic"].item() > 0
    assert total.item() == pytest.approx(plain.item() + 2.0 * terms["ic"].item(), rel=1e-9)


def test_the_obstacle_term_charges_a_band_for_the_obstacle_it_covers_and_pushes_it_off():
    from s2p2_edge_train.losses import e3rs_loss, mask_obstacle_loss

    obstacle = torch.zeros(1, 1, 16, 24)
    obstacle[..., 4:8, 10:14] = 1.0  # a box ahead
    through = torch.zeros(1, 1, 16, 24)
    through[..., :, 10:14] = 1.0  # a band straight through it
    beside = torch.zeros(1, 1, 16, 24)
    beside[..., :, 2:6] = 1.0
    assert mask_obstacle_loss(through, obstacle).item() == pytest.approx(1.0)
    assert mask_obstacle_loss(beside, obstacle).item() == 0.0
    assert mask_obstacle_loss(through, torch.zeros_like(obstacle)).item() == 0.0  # no obstacle: nothing to pay
    logits = torch.zeros(1, 2, 16, 24, requires_grad=True)
    target = torch.zeros(1, 16, 24, dtype=torch.long)
    inv, valid = torch.ones(1, 1, 16, 24), torch.ones(1, 1, 16, 24, dtype=torch.bool)
    plain, _ = e3rs_loss(logits, target, inv, valid)
    total, terms = e3rs_loss(logits, target, inv, valid, obstacle=obstacle, lambda_eo=2.0)
    assert total.item() == pytest.approx(plain.item() + 2.0 * terms["eo"].item())
    total.backward()
    grad = logits.grad[0, 1] - logits.grad[0, 0]  # d loss / d (path logit - other logit)
    assert grad[4:8, 10:14].mean() > 10 * grad[0:2, 0:4].mean() > 0  # the path logit on the box is pushed down most
    with pytest.raises(ValueError, match="obstacle"):
        e3rs_loss(logits, target, inv, valid, lambda_eo=1.0)
