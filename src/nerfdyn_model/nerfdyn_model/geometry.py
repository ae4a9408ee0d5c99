"""Cameras, rays, the workspace grid and rigid transforms (torch; no learning here).

Conventions: world frame, table at z = 0; camera matrices ``P = K [R | t]`` (V, 3, 4) map world
points to pixel indices (OpenCV, pixel centers at integers).
"""

from __future__ import annotations

import torch
from torch import Tensor


def project(points: Tensor, projections: Tensor) -> tuple[Tensor, Tensor]:
    """K^i(x) for every view.

    Args:
        points: (N, 3) world points.
        projections: (V, 3, 4) camera matrices.
    Returns:
        uv: (V, N, 2) pixel coordinates (column, row); depth: (V, N) camera-frame z.
    """
    homog = torch.cat([points, torch.ones_like(points[:, :1])], dim=1)        # (N, 4)
    uvw = torch.einsum('vij,nj->vni', projections, homog)                      # (V, N, 3)
    depth = uvw[..., 2]
    uv = uvw[..., :2] / depth.clamp(min=1e-6).unsqueeze(-1)
    return uv, depth


def scale_projections(projections: Tensor, sx: float, sy: float) -> Tensor:
    """Camera matrices for images resized by (sx, sy) (pixel-center convention)."""
    S = torch.tensor([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]],
                     dtype=projections.dtype, device=projections.device)
    return S @ projections


def camera_centers(projections: Tensor) -> Tensor:
    """(V, 3) camera centers C = -M^-1 p4 of (V, 3, 4) matrices."""
    M, p4 = projections[:, :, :3], projections[:, :, 3:]
    return -(torch.linalg.inv(M) @ p4).squeeze(-1)


def pixel_rays(projection: Tensor, pixels: Tensor) -> tuple[Tensor, Tensor]:
    """Rays through pixel centers of one camera.

    Args:
        projection: (3, 4); pixels: (R, 2) (column, row).
    Returns:
        origins (R, 3) and unit directions (R, 3) in the world frame.
    """
    M_inv = torch.linalg.inv(projection[:, :3])
    origin = -(M_inv @ projection[:, 3])
    homog = torch.cat([pixels.to(projection.dtype), torch.ones_like(pixels[:, :1], dtype=projection.dtype)], 1)
    dirs = homog @ M_inv.T
    dirs = dirs / dirs.norm(dim=1, keepdim=True)
    return origin.expand_as(dirs), dirs


def ray_box_bounds(origins: Tensor, dirs: Tensor, box_min: Tensor, box_max: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Per-ray near/far of the segment inside an axis-aligned box (slab method).

    Returns:
        near (R,), far (R,), hit (R,) bool — rays that miss get near = far = 0.
    """
    inv = 1.0 / torch.where(dirs.abs() < 1e-9, torch.full_like(dirs, 1e-9), dirs)
    t0 = (box_min - origins) * inv
    t1 = (box_max - origins) * inv
    near = torch.minimum(t0, t1).amax(dim=1).clamp(min=0.0)
    far = torch.maximum(t0, t1).amin(dim=1)
    hit = far > near
    return torch.where(hit, near, 0.0), torch.where(hit, far, 0.0), hit


def voxel_centers(box_min, box_max, grid: tuple[int, int, int], device=None) -> Tensor:
    """(D, H, W, 3) voxel centers of X_h: D along z, H along y, W along x; last axis (x, y, z)."""
    D, H, W = grid
    lo = torch.as_tensor(box_min, dtype=torch.float32, device=device)
    hi = torch.as_tensor(box_max, dtype=torch.float32, device=device)
    axes = [lo[a] + (torch.arange(n, dtype=torch.float32, device=device) + 0.5) * (hi[a] - lo[a]) / n
            for a, n in ((2, D), (1, H), (0, W))]
    z, y, x = torch.meshgrid(*axes, indexing='ij')
    return torch.stack([x, y, z], dim=-1)


def quaternion_to_matrix(q: Tensor) -> Tensor:
    """(..., 3, 3) rotation matrices from (..., 4) quaternions (x, y, z, w), normalized first."""
    q = q / q.norm(dim=-1, keepdim=True)
    x, y, z, w = q.unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
    ], dim=-1).reshape(*q.shape[:-1], 3, 3)


def inverse_transform_points(points: Tensor, q: Tensor) -> Tensor:
    """R(q)^T (x - s(q)) for q = (sx, sy, sz, qx, qy, qz, qw): where a point moved by q came from.

    Args:
        points: (N, 3); q: (7,).
    """
    R = quaternion_to_matrix(q[3:7])
    return (points - q[:3]) @ R
