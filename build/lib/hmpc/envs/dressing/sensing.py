"""What the robot and the experimenter can read: F/T at the gripper, the force map, diagnostics.

- The force map assigns every cloth-arm contact force to its nearest taxel (Erickson et al.
  2017) and sums the magnitudes there, so opposing pushes on one taxel add instead of cancelling.
- `arm_in_sleeve` asks whether the arm's centreline pierces the opening: the rim polygon is
  fanned into triangles around its centroid and the centreline segments are intersected with
  them (Moller-Trumbore). An odd count means the arm passes through the opening. A sleeve that
  misses the arm can show low force; only this test tells a miss from success.
- `progress` is the arc length, from the fist's tip along the centreline, of the piercing point.
"""

from __future__ import annotations

import torch


def force_map(contact: torch.Tensor, positions: torch.Tensor, taxels: torch.Tensor) -> torch.Tensor:
    """(B, 37) taxel forces [N] from per-vertex contact forces and positions (V, B, 3)."""
    magnitude = torch.linalg.vector_norm(contact, dim=-1)  # (V, B)
    d = torch.cdist(positions.transpose(0, 1), taxels)  # (B, V, 37)
    nearest = d.argmin(-1)  # (B, V)
    out = torch.zeros(taxels.shape[0], taxels.shape[1], dtype=contact.dtype, device=contact.device)
    return out.scatter_add_(1, nearest, magnitude.transpose(0, 1))


def rim_piercing(rim: torch.Tensor, centerline: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Whether the centreline (B, P, 3) pierces the rim loop (B, R, 3), and at which arc length.

    Returns ``inside`` (B,) bool and ``arc`` (B,) the arc length of the first piercing point
    along the centreline (0 where it does not pierce).
    """
    c = rim.mean(1, keepdim=True)
    v0, v1, v2 = c.expand_as(rim), rim, rim.roll(-1, dims=1)  # fan triangles (B, R, 3)
    p0, p1 = centerline[:, :-1], centerline[:, 1:]  # segments (B, S, 3)
    seg = p1 - p0
    e1, e2 = (v1 - v0)[:, None], (v2 - v0)[:, None]  # (B, 1, R, 3)
    dvec = seg[:, :, None]  # (B, S, 1, 3)
    pvec = torch.linalg.cross(
        dvec.expand_as(e2.expand(-1, seg.shape[1], -1, -1)),
        e2.expand(-1, seg.shape[1], -1, -1),
        dim=-1,
    )
    det = (e1 * pvec).sum(-1)
    ok = det.abs() > 1e-12
    inv = torch.where(ok, 1.0 / torch.where(ok, det, torch.ones_like(det)), torch.zeros_like(det))
    tvec = p0[:, :, None] - v0[:, None]
    u = (tvec * pvec).sum(-1) * inv
    qvec = torch.linalg.cross(tvec, e1.expand_as(tvec), dim=-1)
    w = (dvec * qvec).sum(-1) * inv
    s = (e2 * qvec).sum(-1) * inv  # segment parameter in [0, 1]
    hit = ok & (u >= 0) & (w >= 0) & (u + w <= 1) & (s >= 0) & (s <= 1)  # (B, S, R)
    count = hit.sum((1, 2))
    seg_len = torch.linalg.vector_norm(seg, dim=-1)  # (B, S)
    start = torch.cumsum(seg_len, 1) - seg_len
    arc_hits = start[:, :, None] + s * seg_len[:, :, None]
    arc = torch.where(hit, arc_hits, torch.full_like(arc_hits, float("inf"))).amin((1, 2))
    inside = count % 2 == 1
    return inside, torch.where(inside, arc, torch.zeros_like(arc))
