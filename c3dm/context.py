"""Context constraining: the fixation window, its schedule and jitter, zoom and mask, and the
frame transforms global <-> window <-> pixel.

All geometry is in torch, batched, with 3x3 homogeneous matrices. Coordinates (see
``c3dm.frames``): *grid* coordinates g in [-1, 1]^2 span the image; a window is a centre ``c``
(grid) and a half-side ``s`` (1 = the whole image); *window* coordinates are q = (g - c) / s.
A pose's normalised (x, y) maps to grid coordinates by the affine ``G`` of
:func:`c3dm.frames.action_xy_to_grid`.

Choices the paper leaves open (and why):

* **Zoom window schedule**: s(t) = r + (1 - r) t, linear from the whole image at t = T to the
  ``zoom_ratio`` r at t = 0 (paper: r = 0.2 in simulation). Linear in t keeps the window's
  shrink per inference step constant.
* **Mask window schedule**: s(t) = max(t, floor): the paper's side H t / T with a floor (default
  = zoom_ratio) so the last steps still see the target whole.
* **Jitter**: the window centre is p + d with d ~ U(-j(t), j(t)) s per axis and
  j(t) = j0 + j1 t (default 0.1 + 0.5 t, always < 1, so p stays inside the window). A prototype
  showed that a fixed large jitter (0.6) keeps the encoder from ever seeing the target near the
  window's centre at small t, where its orientation must be read; at inference the next
  fixation point lies about sigma(t) away from the true one, so jitter shrinking with t matches
  the test-time error it stands in for.
* **Windows stay inside the image** (zoom and mask alike): the centre is clamped to
  [-1 + s, 1 - s], which keeps p inside (p is in the image) and never looks off the image at
  large s: at s = 1 the window is the whole image whatever p is, so the first inference step
  sees the global observation O_T, as algorithm 2 asks, and training at t = 1 sees the same.
* **Sampling**: one affine ``grid_sample`` per image from the cached high-resolution image,
  composed with the rotation augmentation, at ``supersample`` times the output size and then
  average-pooled (anti-aliasing when the window is large). Where the window (rotated) leaves
  the image, the background colour fills in.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def zoom_half(t: torch.Tensor, ratio: float) -> torch.Tensor:
    """Zoom window half-side s(t) = ratio + (1 - ratio) t."""
    return ratio + (1.0 - ratio) * t.clamp(0.0, 1.0)


def mask_half(t: torch.Tensor, floor: float) -> torch.Tensor:
    """Mask window half-side s(t) = max(t, floor)."""
    return t.clamp(0.0, 1.0).clamp_min(floor)


def jitter(t: torch.Tensor, half: torch.Tensor, j0: float, j1: float,
           generator: torch.Generator | None, jmax: float = 0.999) -> torch.Tensor:
    """Window-centre offsets ``(B, 2)``: U(-j, j) * half per axis, j = min(j0 + j1 t, jmax) < 1."""
    frac = (j0 + j1 * t.clamp(0.0, 1.0)).clamp(0.0, min(jmax, 0.999))
    u = torch.rand(t.shape[0], 2, generator=generator) * 2 - 1
    return u * (frac * half)[:, None]


def window_centre(p: torch.Tensor, half: torch.Tensor, offset: torch.Tensor | None = None,
                  clamp: bool = True) -> torch.Tensor:
    """Centre ``(B, 2)`` of the window around fixation ``p (B, 2)`` (grid coordinates)."""
    c = p if offset is None else p + offset
    if clamp:
        lim = (1.0 - half)[:, None]
        c = torch.maximum(torch.minimum(c, lim), -lim)
    return c


# --- homogeneous 2-D affine matrices ---------------------------------------------------------

def affine(a: torch.Tensor, xy: torch.Tensor) -> torch.Tensor:
    """Apply ``a (B|1, 3, 3)`` to points ``xy (B, 2)``."""
    return (a[..., :2, :2] @ xy[..., None]).squeeze(-1) + a[..., :2, 2]


def window_matrix(c: torch.Tensor, half: torch.Tensor) -> torch.Tensor:
    """``(B, 3, 3)``: window coordinates q -> grid coordinates g = c + s q."""
    m = torch.zeros(c.shape[0], 3, 3, dtype=c.dtype)
    m[:, 0, 0] = half
    m[:, 1, 1] = half
    m[:, :2, 2] = c
    m[:, 2, 2] = 1
    return m


def rotation_matrix(theta: torch.Tensor) -> torch.Tensor:
    """``(B, 3, 3)`` counter-clockwise rotation about the origin."""
    m = torch.zeros(theta.shape[0], 3, 3, dtype=theta.dtype)
    cos, sin = theta.cos(), theta.sin()
    m[:, 0, 0], m[:, 0, 1], m[:, 1, 0], m[:, 1, 1] = cos, -sin, sin, cos
    m[:, 2, 2] = 1
    return m


def xy_global_to_window(xy: torch.Tensor, g_from_a: torch.Tensor, c: torch.Tensor,
                        half: torch.Tensor) -> torch.Tensor:
    """A pose's normalised (x, y) re-expressed in the window's frame.

    The window frame is the action frame the task would have if the window were the whole
    image: ``a_win = G^-1((G a - c) / s)``. ``xy, c: (B, 2)``, ``half: (B,)``,
    ``g_from_a: (3, 3)`` or per sample ``(B, 3, 3)``.
    """
    g = g_from_a if g_from_a.dim() == 3 else g_from_a[None]
    return affine(torch.linalg.inv(g) @ torch.linalg.inv(window_matrix(c, half)) @ g, xy)


def xy_window_to_global(xy_win: torch.Tensor, g_from_a: torch.Tensor, c: torch.Tensor,
                        half: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`xy_global_to_window`."""
    g = g_from_a if g_from_a.dim() == 3 else g_from_a[None]
    return affine(torch.linalg.inv(g) @ window_matrix(c, half) @ g, xy_win)


def pixel_to_grid(uv: torch.Tensor, size: int) -> torch.Tensor:
    return 2.0 * uv / size - 1.0


def grid_to_pixel(g: torch.Tensor, size: int) -> torch.Tensor:
    return (g + 1.0) * size / 2.0


# --- sampling ---------------------------------------------------------------------------------

def sample_window(image_hr: torch.Tensor, background: torch.Tensor, c: torch.Tensor,
                  half: torch.Tensor, out_size: int, rot_grid: torch.Tensor | None = None,
                  supersample: int = 2) -> torch.Tensor:
    """Cut the window ``(c, half)`` out of the (optionally rotated) high-res image.

    image_hr: (B, C, Hh, Wh) float; background: (B, C); c: (B, 2); half: (B,);
    rot_grid: (B, 3, 3) rotation of the augmented image in grid coordinates (augmented image
    I'(g) = I(rot_grid^-1 g)), or None. Returns (B, C, out_size, out_size).
    """
    b = image_hr.shape[0]
    theta = window_matrix(c.to(image_hr.dtype), half.to(image_hr.dtype))
    if rot_grid is not None:
        theta = torch.linalg.inv(rot_grid.to(image_hr.dtype)) @ theta
    n = out_size * supersample
    grid = F.affine_grid(theta[:, :2], (b, 1, n, n), align_corners=False)
    img = F.grid_sample(image_hr, grid, mode="bilinear", padding_mode="border",
                        align_corners=False)
    inside = (grid.abs() <= 1.0).all(-1, keepdim=True).permute(0, 3, 1, 2).to(img.dtype)
    if supersample > 1:
        img, inside = F.avg_pool2d(img, supersample), F.avg_pool2d(inside, supersample)
    return img * inside + (1.0 - inside) * background[:, :, None, None]


def apply_mask(image: torch.Tensor, background: torch.Tensor, c: torch.Tensor,
               half: torch.Tensor) -> torch.Tensor:
    """Set pixels whose centres lie outside the window ``(c, half)`` to the background.

    image: (B, C, H, W) (the whole image, grid coordinates span it); c: (B, 2); half: (B,).
    """
    _, _, h, w = image.shape
    gx = (torch.arange(w, dtype=image.dtype) + 0.5) * 2 / w - 1
    gy = (torch.arange(h, dtype=image.dtype) + 0.5) * 2 / h - 1
    inside_x = (gx[None] - c[:, :1]).abs() <= half[:, None]
    inside_y = (gy[None] - c[:, 1:]).abs() <= half[:, None]
    inside = (inside_y[:, :, None] & inside_x[:, None, :])[:, None]
    return torch.where(inside, image, background[:, :, None, None].expand_as(image))
