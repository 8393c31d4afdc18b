"""S2P2 training losses (Section III-C): PPG guiding losses and the best-fit regression plane loss.

Pixel conventions follow ``s2p2_edge.geometry``: u right (column), v down (row),
pixel centres at integer coordinates, the image spans u in [-0.5, W - 0.5]. For the
plane fit, u and v are normalised to [-1, 1] over the pixel centres
(u_n = 2u / (W - 1) - 1, likewise v), which is also ``grid_sample``'s
``align_corners=True`` convention.

Best-fit regression plane. The paper fits inverse depth 1/I_D with
f(a, q, phi) = a0 + a1 (-u sin phi + v cos phi). With c0 = a0, c1 = -a1 sin phi,
c2 = a1 cos phi that family is exactly the plane c0 + c1 u + c2 v (any plane maps to
a1 = hypot(c1, c2), phi = atan2(-c1, c2)), so the optimum is a weighted linear least
squares with a closed-form solution from the 3x3 normal equations. The loss is the
weighted mean squared residual at that optimum.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

#: The paper's weights of the plane losses.
LAMBDA_ER = 0.10
LAMBDA_IR = 0.15
#: Relative ridge added to the normal equations (times the total weight).
RIDGE = 1e-6
_EPS = 1e-12


def normalise_pixels(u: torch.Tensor, v: torch.Tensor, height: int, width: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixel coordinates -> [-1, 1] over the pixel centres (align_corners=True)."""
    return 2.0 * u / max(width - 1, 1) - 1.0, 2.0 * v / max(height - 1, 1) - 1.0


def fit_plane(
    u: torch.Tensor, v: torch.Tensor, z: torch.Tensor, w: torch.Tensor, ridge: float = RIDGE
) -> tuple[torch.Tensor, torch.Tensor]:
    """Weighted least-squares plane z ~ c0 + c1 u + c2 v over N points per sample.

    Args:
        u, v, z, w: (B, N); w >= 0 are the weights (0 = the point does not count). Points
            with w = 0 must still have finite u, v, z.
        ridge: relative Tikhonov term, ``ridge * sum(w)`` (plus 1e-12) added to the diagonal
            of the normal equations, so empty or degenerate samples stay solvable.

    Returns:
        coeffs (B, 3) = (c0, c1, c2) and the weighted mean squared residual (B,),
        sum(w r^2) / sum(w); 0 for a sample with no weight.
    """
    ones = torch.ones_like(u)
    X = torch.stack([ones, u, v], dim=-1)  # (B, N, 3)
    Xw = X * w.unsqueeze(-1)
    A = Xw.transpose(1, 2) @ X  # (B, 3, 3)
    b = (Xw * z.unsqueeze(-1)).sum(dim=1)  # (B, 3)
    total = w.sum(dim=1)  # (B,)
    eye = torch.eye(3, dtype=A.dtype, device=A.device)
    A = A + (ridge * total + _EPS).view(-1, 1, 1) * eye
    coeffs = torch.linalg.solve(A, b.unsqueeze(-1)).squeeze(-1)  # (B, 3)
    residual = z - (X @ coeffs.unsqueeze(-1)).squeeze(-1)
    mse = (w * residual.square()).sum(dim=1) / (total + _EPS)
    return coeffs, mse


def _image_points(
    inv_depth: torch.Tensor, weights: torch.Tensor, valid: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Flatten (B,1,H,W) maps to (B, H*W) normalised u, v, z and weight (invalid -> weight 0, z 0)."""
    if inv_depth.dim() != 4 or inv_depth.shape[1] != 1:
        raise ValueError(f"inv_depth must have shape (B, 1, H, W), got {tuple(inv_depth.shape)}")
    if weights.shape != inv_depth.shape or valid.shape != inv_depth.shape:
        raise ValueError(
            f"weights {tuple(weights.shape)} and valid {tuple(valid.shape)} must match "
            f"inv_depth {tuple(inv_depth.shape)}"
        )
    B, _, H, W = inv_depth.shape
    valid = valid.bool()
    vv, uu = torch.meshgrid(
        torch.arange(H, dtype=inv_depth.dtype, device=inv_depth.device),
        torch.arange(W, dtype=inv_depth.dtype, device=inv_depth.device),
        indexing="ij",
    )
    un, vn = normalise_pixels(uu, vv, H, W)
    z = torch.where(valid, inv_depth, torch.zeros_like(inv_depth)).reshape(B, -1)
    w = torch.where(valid, weights, torch.zeros_like(weights)).reshape(B, -1)
    return un.reshape(1, -1).expand(B, -1), vn.reshape(1, -1).expand(B, -1), z, w


def plane_fit_coefficients(
    inv_depth: torch.Tensor, weights: torch.Tensor, valid: torch.Tensor, ridge: float = RIDGE
) -> torch.Tensor:
    """The weighted best-fit plane of inverse depth over an image, (B, 3) = (c0, c1, c2).

    1/I_D(u, v) ~ c0 + c1 u_n + c2 v_n with u_n, v_n the normalised pixel coordinates
    (module doc). Arguments as :func:`plane_fit_loss`.
    """
    return fit_plane(*_image_points(inv_depth, weights, valid), ridge=ridge)[0]


def plane_fit_loss(
    inv_depth: torch.Tensor, weights: torch.Tensor, valid: torch.Tensor, ridge: float = RIDGE
) -> torch.Tensor:
    """L_ER per sample: weighted mean squared residual of the best-fit inverse-depth plane.

    Args:
        inv_depth: (B, 1, H, W) inverse depth 1/I_D, 1/m. Values at invalid pixels are
            ignored and may be anything (inf, NaN).
        weights: (B, 1, H, W) >= 0, how much each pixel belongs to the path. E3RS passes
            its path probability (softmax class 1). The paper counts only pixels with
            probability > 0.5, which gives the mask no gradient; the soft weight is what
            lets L_ER train the network (pass ``(p > 0.5).float()`` for the paper's form).
        valid: (B, 1, H, W) bool, pixels with a depth measurement.

    Returns:
        (B,) sum(w r^2) / sum(w) over valid pixels, r the residual to the fitted plane;
        0 where no valid pixel has weight. Differentiable w.r.t. ``weights``.
    """
    return fit_plane(*_image_points(inv_depth, weights, valid), ridge=ridge)[1]


def project_nodes(
    nodes: torch.Tensor, P: torch.Tensor, eps: float = 1e-6
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Ground nodes (B, N, 2) [x, y] metres (projected body frame) -> pixels with P (B, 3, 4).

    [u w, v w, w] = P @ [x, y, 0, 1]. Returns u, v (B, N) pixels and ``in_front`` (B, N)
    bool (w > eps); points behind the camera get u = v = -1e3 (off-image), no NaN/inf.
    """
    if nodes.dim() != 3 or nodes.shape[-1] != 2:
        raise ValueError(f"nodes must have shape (B, N, 2), got {tuple(nodes.shape)}")
    if P.shape != (nodes.shape[0], 3, 4):
        raise ValueError(f"P must have shape (B, 3, 4) = ({nodes.shape[0]}, 3, 4), got {tuple(P.shape)}")
    P = P.to(nodes.dtype)
    homog = nodes @ P[:, :, :2].transpose(1, 2) + P[:, :, 3].unsqueeze(1)  # (B, N, 3); z = 0 drops column 2
    w = homog[..., 2]
    in_front = w > eps
    w_safe = torch.where(in_front, w, torch.ones_like(w))
    off = torch.full_like(w, -1e3)
    u = torch.where(in_front, homog[..., 0] / w_safe, off)
    v = torch.where(in_front, homog[..., 1] / w_safe, off)
    return u, v, in_front


def sample_at_nodes(nodes: torch.Tensor, inv_depth: torch.Tensor, valid: torch.Tensor, P: torch.Tensor):
    """Project nodes and sample inverse depth and validity there (bilinear).

    Returns normalised u_n, v_n (B, N) (clamped to [-1.5, 1.5]), the inverse depth (B, N)
    averaged over the valid neighbours only, and the weight (B, N) = bilinear sample of
    the validity mask (0 off-image, behind the camera, or with only invalid neighbours).
    """
    B, _, H, W = inv_depth.shape
    u, v, in_front = project_nodes(nodes, P)
    un, vn = normalise_pixels(u, v, H, W)
    un, vn = un.clamp(-1.5, 1.5), vn.clamp(-1.5, 1.5)
    grid = torch.stack([un, vn], dim=-1).unsqueeze(1)  # (B, 1, N, 2)
    valid_f = valid.to(nodes.dtype)
    z_masked = torch.where(valid.bool(), inv_depth.to(nodes.dtype), torch.zeros_like(valid_f))
    num = F.grid_sample(z_masked, grid, mode="bilinear", padding_mode="zeros", align_corners=True)[:, 0, 0]
    den = F.grid_sample(valid_f, grid, mode="bilinear", padding_mode="zeros", align_corners=True)[:, 0, 0]
    weight = torch.where(in_front, den, torch.zeros_like(den))
    z = num / den.clamp_min(1e-6)
    return un, vn, z, weight


def node_plane_loss(
    nodes: torch.Tensor, inv_depth: torch.Tensor, valid: torch.Tensor, P: torch.Tensor, ridge: float = RIDGE
) -> torch.Tensor:
    """L_IR per sample: the best-fit plane residual of inverse depth at the projected nodes.

    Args:
        nodes: (B, N, 2) predicted nodes [x, y], metres, projected body frame.
        inv_depth: (B, 1, H, W) inverse depth, 1/m (invalid pixels ignored).
        valid: (B, 1, H, W) bool, pixels with a depth measurement.
        P: (B, 3, 4) projection: [u w, v w, w] = P @ [x, y, 0, 1], u, v in pixels.

    Returns:
        (B,) weighted mean squared residual over the nodes, the weight of a node being the
        bilinearly sampled validity (nodes off the image, behind the camera or on holes
        count 0). Differentiable w.r.t. the node positions (through u, v and the sampling).
    """
    un, vn, z, w = sample_at_nodes(nodes, inv_depth, valid, P)
    return fit_plane(un, vn, z, w, ridge=ridge)[1]


def path_ce_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """L_EP: cross entropy of E3RS logits (B, 2, H, W) vs the PPG path label (B, H, W) long."""
    return F.cross_entropy(logits, target.long())


def node_l2_loss(nodes: torch.Tensor, target_nodes: torch.Tensor) -> torch.Tensor:
    """L_IP: mean over nodes and batch of ||p_hat - p||_2, metres. Both (B, N, 2)."""
    if nodes.shape != target_nodes.shape:
        raise ValueError(f"nodes {tuple(nodes.shape)} and target_nodes {tuple(target_nodes.shape)} differ")
    # sqrt(x + tiny) keeps the gradient finite when a node is exactly on target.
    return torch.sqrt((nodes - target_nodes).square().sum(dim=-1) + 1e-12).mean()


#: Points sampled on each segment of a path (start -> node 1 -> ... -> node N) by :func:`path_clearance_loss`.
CLEARANCE_SAMPLES = 4


def sample_path(nodes: torch.Tensor, per_segment: int = CLEARANCE_SAMPLES) -> torch.Tensor:
    """(B, N, 2) nodes -> (B, N * per_segment, 2) points along the polyline from the start (0, 0) through them,
    ``per_segment`` evenly spaced on each segment, its far end included."""
    start = torch.zeros_like(nodes[:, :1])
    a, b = torch.cat([start, nodes[:, :-1]], dim=1), nodes
    t = torch.arange(1, per_segment + 1, dtype=nodes.dtype, device=nodes.device) / per_segment
    pts = a[:, :, None] + (b - a)[:, :, None] * t[None, None, :, None]  # (B, N, S, 2)
    return pts.reshape(nodes.shape[0], -1, 2)


def sample_clearance(points: torch.Tensor, clearance: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
    """The clearance map (B, 1, rows, cols) (metres, :meth:`s2p2_edge.ppg.costmap.Costmap.clearance`) at
    (B, M, 2) projected-body points, bilinear between cell centres, the border value off the grid. ``grid`` (B, 3)
    is each map's (x_min, y_min, resolution); rows run along x, columns along y."""
    rows, cols = clearance.shape[-2:]
    x_min, y_min, res = (grid[:, i].to(points.dtype)[:, None] for i in range(3))
    r = (points[..., 0] - x_min) / res - 0.5  # fractional row of the point (cell centres at integers)
    c = (points[..., 1] - y_min) / res - 0.5
    where = torch.stack([2.0 * c / max(cols - 1, 1) - 1.0, 2.0 * r / max(rows - 1, 1) - 1.0], dim=-1)
    return F.grid_sample(
        clearance.to(points.dtype), where.unsqueeze(1), mode="bilinear", padding_mode="border", align_corners=True
    )[:, 0, 0]


def path_clearance_loss(
    nodes: torch.Tensor, target_nodes: torch.Tensor, clearance: torch.Tensor, grid: torch.Tensor, margin_m: float
) -> torch.Tensor:
    """L_IC per sample: how much less clear of the labelled costmap's obstacles the path runs than its label.

    Both paths are sampled alike (:func:`sample_path`); at each point the predicted path pays
    ``relu(min(margin_m, label's clearance) - its clearance)`` metres, averaged over the points. A path at
    least as clear as its label, or ``margin_m`` clear, pays nothing; one through an obstacle pays its depth
    in it, and the gradient pushes it out along the clearance's slope. The label's own clearance caps the
    demand, so the term never asks for more than the teacher achieved (a start beside an obstacle, a door).

    Args:
        nodes, target_nodes: (B, N, 2) predicted and label nodes, metres; clearance (B, 1, rows, cols) and
        grid (B, 3) as :func:`sample_clearance`.
    """
    pred = sample_clearance(sample_path(nodes), clearance, grid)
    label = sample_clearance(sample_path(target_nodes), clearance, grid)
    return F.relu(torch.clamp(label, max=margin_m) - pred).mean(dim=1)


def mask_obstacle_loss(prob: torch.Tensor, obstacle: torch.Tensor) -> torch.Tensor:
    """L_EO per sample: the mean path probability over the pixels the frame's segmentation marks obstacle.

    Args:
        prob: (B, 1, H, W) path probability (softmax class 1); obstacle: (B, 1, H, W) 0/1, the segmentation
            PPG planned the label on (self-supervised: the camera's own on a recording).

    Returns:
        (B,) in [0, 1]; 0 for a frame without obstacle pixels. A band drawn straight into an obstacle pays
        for every obstacle pixel it covers, however few of the image's pixels they are, which the cross
        entropy (a mean over every pixel) barely notices: the term makes the mask depend on what the image
        shows (docs/training.md).
    """
    obstacle = obstacle.to(prob.dtype)
    return (prob * obstacle).sum(dim=(1, 2, 3)) / obstacle.sum(dim=(1, 2, 3)).clamp_min(1.0)


def e3rs_loss(
    logits: torch.Tensor,
    target: torch.Tensor,
    inv_depth: torch.Tensor,
    valid: torch.Tensor,
    lambda_er: float = LAMBDA_ER,
    obstacle: torch.Tensor | None = None,
    lambda_eo: float = 0.0,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """L_E = L_EP + lambda_ER L_ER; L_ER weighted by the softmax path probability, batch mean. With
    ``lambda_eo`` > 0 and the frames' ``obstacle`` masks, plus lambda_EO L_EO (:func:`mask_obstacle_loss`; not
    the paper's)."""
    ep = path_ce_loss(logits, target)
    prob = torch.softmax(logits, dim=1)[:, 1:2]
    er = plane_fit_loss(inv_depth, prob, valid).mean()
    total, terms = ep + lambda_er * er, {"ep": ep, "er": er}
    if lambda_eo > 0:
        if obstacle is None:
            raise ValueError("lambda_eo > 0 needs the frames' obstacle masks")
        eo = mask_obstacle_loss(prob, obstacle).mean()
        total, terms["eo"] = total + lambda_eo * eo, eo
    return total, terms


def i3rs_loss(
    nodes: torch.Tensor,
    target_nodes: torch.Tensor,
    inv_depth: torch.Tensor,
    valid: torch.Tensor,
    P: torch.Tensor,
    lambda_ir: float = LAMBDA_IR,
    clearance: dict | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """L_I = L_IP + lambda_IR L_IR (L_IR a batch mean), plus lambda_IC L_IC when ``clearance`` is given: a dict
    with the batch's ``clearance`` and ``grid`` tensors, ``weight`` (lambda_IC) and ``margin_m``
    (:func:`path_clearance_loss`; not the paper's, see docs/training.md)."""
    ip = node_l2_loss(nodes, target_nodes)
    ir = node_plane_loss(nodes, inv_depth, valid, P).mean()
    total, terms = ip + lambda_ir * ir, {"ip": ip, "ir": ir}
    if clearance is not None:
        ic = path_clearance_loss(
            nodes, target_nodes, clearance["clearance"], clearance["grid"], clearance["margin_m"]
        ).mean()
        total, terms["ic"] = total + clearance["weight"] * ic, ic
    return total, terms


#: Weight of every mode but the winner in :func:`i3rs_modes_loss`'s path term, shared among them: enough to
#: keep a mode that never wins near the data (so it can start winning), too little to pull the modes together.
OTHER_MODES_WEIGHT = 0.05
#: Weight of the mode-score cross entropy.
LAMBDA_MODE = 0.5


def i3rs_modes_loss(
    nodes: torch.Tensor,
    scores: torch.Tensor,
    target_nodes: torch.Tensor,
    inv_depth: torch.Tensor,
    valid: torch.Tensor,
    P: torch.Tensor,
    lambda_ir: float = LAMBDA_IR,
    lambda_mode: float = LAMBDA_MODE,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """L_I for an I3RS with several modes, winner takes all: per sample the mode nearest the label (mean node
    distance) carries L_IP and L_IR, the others share :data:`OTHER_MODES_WEIGHT` of L_IP, and the scores learn
    to pick the winner (cross entropy).

    Args:
        nodes: (B, K, N, 2) every mode's nodes, metres; scores: (B, K) logits; the rest as :func:`i3rs_loss`.
    """
    if nodes.dim() != 4 or nodes.shape[:2] != scores.shape or nodes.shape[2:] != target_nodes.shape[1:]:
        raise ValueError(
            f"nodes {tuple(nodes.shape)}, scores {tuple(scores.shape)} and target_nodes "
            f"{tuple(target_nodes.shape)} do not match"
        )
    dist = torch.sqrt((nodes - target_nodes[:, None]).square().sum(dim=-1) + 1e-12).mean(dim=-1)  # (B, K)
    best = dist.detach().argmin(dim=1)
    won = dist.gather(1, best[:, None]).squeeze(1)
    k = nodes.shape[1]
    others = (dist.sum(dim=1) - won) / max(k - 1, 1)
    ip = won.mean()
    chosen = nodes[torch.arange(nodes.shape[0]), best]
    ir = node_plane_loss(chosen, inv_depth, valid, P).mean()
    mode = F.cross_entropy(scores, best)
    total = ip + OTHER_MODES_WEIGHT * others.mean() + lambda_ir * ir + lambda_mode * mode
    return total, {"ip": ip, "ir": ir, "mode": mode}
