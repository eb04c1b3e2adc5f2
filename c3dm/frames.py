"""Action space and image frames shared by every task, policy and simulator.

Conventions (used everywhere in the project):

* **Action**: a pick-and-place action is two 6-DoF poses, 12 numbers:
  ``[pick x, y, z, rz, rx, ry, place x, y, z, rz, rx, ry]`` -- position in metres in the
  world (= camera) frame, then Euler angles in radians about z, x, y, in that order
  (``R = Rz(rz) @ Rx(rx) @ Ry(ry)``). A push uses the same layout (start pose, end pose).
  Policies see it normalised to [-1, 1] per dimension by the task's :class:`ActionSpace`.
  A dimension whose bounds are equal is constant and normalises to 0.
* **Pixels**: ``u`` is the column, ``v`` the row, continuous; pixel ``(row r, col c)`` covers
  ``[c, c+1) x [r, r+1)``, so its centre is at ``(c + 0.5, r + 0.5)``.
* **imgTreal**: a 3x3 affine matrix taking homogeneous world ``(x, y, 1)`` to low-resolution
  pixels ``(u, v, 1)``. The high-resolution image (``hr_factor`` times larger) uses
  ``diag(f, f, 1) @ imgTreal``.
* **Grid coordinates**: torch's ``grid_sample`` convention with ``align_corners=False``:
  ``gx = 2u/W - 1``, ``gy = 2v/H - 1``; the image spans [-1, 1] on both axes whatever its
  resolution, which is why windows are expressed in grid coordinates.
* **Window**: a square window of centre ``c`` (grid coordinates) and half-side ``s`` (1 = the
  whole image). Window coordinates ``q = (g - c) / s`` span [-1, 1] inside the window.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

POSE_FIELDS = ("x", "y", "z", "rz", "rx", "ry")
ACTION_FIELDS = tuple(f"pick_{f}" for f in POSE_FIELDS) + tuple(f"place_{f}" for f in POSE_FIELDS)
ACTION_DIM = 12
POSE_DIM = 6


@dataclass(frozen=True)
class ActionLayout:
    """Where each chain's pose lies in the 12-D action, and each field in a pose.

    Chain ``k`` (0 = pick or push start, 1 = place or push end) is ``action[..., pose(k)]``;
    inside a pose, ``x, y`` are ``[0:2]``, ``z`` is 2, the yaw ``rz`` is 3, ``rx, ry`` ``[4:6]``.
    Use :data:`LAYOUT` instead of literal offsets.
    """

    chains: tuple[str, ...] = ("pick", "place")
    pose_dim: int = POSE_DIM
    yaw_in_pose: int = 3

    def offset(self, chain: int) -> int:
        return chain * self.pose_dim

    def pose(self, chain: int) -> slice:
        return slice(self.offset(chain), self.offset(chain) + self.pose_dim)

    def xy(self, chain: int) -> slice:
        return slice(self.offset(chain), self.offset(chain) + 2)

    def position(self, chain: int) -> slice:
        return slice(self.offset(chain), self.offset(chain) + 3)

    def rotation(self, chain: int) -> slice:
        return slice(self.offset(chain) + 3, self.offset(chain) + self.pose_dim)

    def yaw(self, chain: int) -> int:
        return self.offset(chain) + self.yaw_in_pose

    @property
    def yaws(self) -> tuple[int, ...]:
        return tuple(self.yaw(k) for k in range(len(self.chains)))


LAYOUT = ActionLayout()


@dataclass(frozen=True)
class ActionSpace:
    """Per-dimension bounds of the 12-D action and which dimensions wrap around.

    A periodic dimension (a yaw) wraps modulo ``high - low``; rotation augmentation and error
    metrics use this.
    """

    low: tuple[float, ...]
    high: tuple[float, ...]
    periodic: tuple[bool, ...] = field(default=(False,) * ACTION_DIM)

    def __post_init__(self) -> None:
        for name in ("low", "high", "periodic"):
            if len(getattr(self, name)) != ACTION_DIM:
                raise ValueError(f"ActionSpace.{name} needs {ACTION_DIM} values")
        for i, (lo, hi) in enumerate(zip(self.low, self.high, strict=True)):
            if hi < lo:
                raise ValueError(f"ActionSpace: high < low in {ACTION_FIELDS[i]} ({hi} < {lo})")
            if self.periodic[i] and hi <= lo:
                raise ValueError(f"ActionSpace: periodic {ACTION_FIELDS[i]} needs high > low")

    @property
    def active(self) -> np.ndarray:
        """Boolean mask (12,) of the dimensions that are not constant."""
        return np.asarray(self.high) > np.asarray(self.low)

    def _centre_half(self) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = np.asarray(self.low, np.float64), np.asarray(self.high, np.float64)
        half = (hi - lo) / 2
        return (hi + lo) / 2, np.where(half > 0, half, 1.0)

    def normalize(self, action: np.ndarray) -> np.ndarray:
        """World action ``(..., 12)`` -> normalised ``(..., 12)`` in [-1, 1]."""
        centre, half = self._centre_half()
        out = (np.asarray(action, np.float64) - centre) / half
        return np.where(self.active, out, 0.0)

    def denormalize(self, action_n: np.ndarray) -> np.ndarray:
        """Normalised action ``(..., 12)`` -> world units."""
        centre, half = self._centre_half()
        return np.where(self.active, np.asarray(action_n, np.float64) * half + centre, centre)

    def wrap(self, action: np.ndarray) -> np.ndarray:
        """Wrap periodic dimensions of a world action into ``[low, high)``."""
        a = np.array(action, np.float64, copy=True)
        lo, hi = np.asarray(self.low), np.asarray(self.high)
        per = np.asarray(self.periodic)
        a[..., per] = (a[..., per] - lo[per]) % (hi[per] - lo[per]) + lo[per]
        return a

    def error(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Signed difference ``a - b`` in world units, the shortest way round periodic dims."""
        d = np.asarray(a, np.float64) - np.asarray(b, np.float64)
        lo, hi = np.asarray(self.low), np.asarray(self.high)
        per = np.asarray(self.periodic)
        period = np.where(per, hi - lo, 1.0)
        wrapped = (d + period / 2) % period - period / 2
        return np.where(per, wrapped, d)

    def to_dict(self) -> dict:
        return {"low": list(self.low), "high": list(self.high), "periodic": list(self.periodic)}

    @classmethod
    def from_dict(cls, d: dict) -> ActionSpace:
        return cls(tuple(d["low"]), tuple(d["high"]), tuple(bool(p) for p in d["periodic"]))


@dataclass(frozen=True)
class ImageFrame:
    """The top-down camera's geometry: imgTreal and the image sizes.

    ``img_T_real`` maps world metres to *low-resolution* pixels; the high-resolution image is
    ``hr_factor`` times larger on each side. Images are square.
    """

    img_T_real: tuple[tuple[float, ...], ...]
    size: int
    hr_factor: int = 4

    def __post_init__(self) -> None:
        m = np.asarray(self.img_T_real, np.float64)
        if m.shape != (3, 3) or not np.allclose(m[2], [0, 0, 1]):
            raise ValueError("ImageFrame.img_T_real must be a 3x3 affine matrix")
        if abs(np.linalg.det(m[:2, :2])) < 1e-12:
            raise ValueError("ImageFrame.img_T_real is singular")
        if self.size < 8 or self.hr_factor < 1:
            raise ValueError("ImageFrame: size must be >= 8 and hr_factor >= 1")

    @classmethod
    def top_down(cls, x_range: tuple[float, float], y_range: tuple[float, float], size: int,
                 hr_factor: int = 4) -> ImageFrame:
        """Camera over a square workspace: columns grow with +x, rows grow with -y.

        The image looks like the table seen from above with x to the right and y up.
        """
        (x0, x1), (y0, y1) = x_range, y_range
        if not math.isclose(x1 - x0, y1 - y0, rel_tol=1e-9):
            raise ValueError("ImageFrame.top_down needs a square workspace")
        k = size / (x1 - x0)
        m = ((k, 0.0, -k * x0), (0.0, -k, k * y1), (0.0, 0.0, 1.0))
        return cls(m, size, hr_factor)

    @property
    def hr_size(self) -> int:
        return self.size * self.hr_factor

    def metres_per_px(self, window: float = 1.0) -> float:
        """What a view of the window of half-side ``window`` (grid units: 1 is the whole
        image, C3DM's last zoom window is ``zoom_ratio``) resolves, in world units per pixel:
        its ``size`` output pixels or the high-resolution source's, whichever is coarser."""
        side = self.size / math.sqrt(abs(np.linalg.det(self.matrix[:2, :2])))
        return max(window * side / self.size, side / self.hr_size)

    @property
    def matrix(self) -> np.ndarray:
        return np.asarray(self.img_T_real, np.float64)

    def world_to_pixel(self, xy: np.ndarray, hr: bool = False) -> np.ndarray:
        """World ``(..., 2)`` -> pixel ``(..., 2)`` as (u, v), low or high resolution."""
        xy = np.asarray(xy, np.float64)
        m = self.matrix
        uv = xy @ m[:2, :2].T + m[:2, 2]
        return uv * (self.hr_factor if hr else 1)

    def pixel_to_world(self, uv: np.ndarray, hr: bool = False) -> np.ndarray:
        uv = np.asarray(uv, np.float64) / (self.hr_factor if hr else 1)
        m = np.linalg.inv(self.matrix)
        return uv @ m[:2, :2].T + m[:2, 2]

    def pixel_to_grid(self, uv: np.ndarray, hr: bool = False) -> np.ndarray:
        n = self.hr_size if hr else self.size
        return 2 * np.asarray(uv, np.float64) / n - 1

    def grid_to_pixel(self, g: np.ndarray, hr: bool = False) -> np.ndarray:
        n = self.hr_size if hr else self.size
        return (np.asarray(g, np.float64) + 1) * n / 2

    def to_dict(self) -> dict:
        return {"img_T_real": [list(r) for r in self.img_T_real], "size": self.size,
                "hr_factor": self.hr_factor}

    @classmethod
    def from_dict(cls, d: dict) -> ImageFrame:
        return cls(tuple(tuple(float(v) for v in r) for r in d["img_T_real"]), int(d["size"]),
                   int(d["hr_factor"]))


def action_xy_to_grid(space: ActionSpace, frame: ImageFrame, chain: int) -> np.ndarray:
    """The 3x3 affine map from chain ``chain``'s normalised (x, y) to grid coordinates.

    Composes denormalisation, imgTreal and pixel -> grid into one matrix, so policies work in
    normalised units only.
    """
    centre, half = space._centre_half()
    i = LAYOUT.offset(chain)
    denorm = np.array([[half[i], 0, centre[i]], [0, half[i + 1], centre[i + 1]], [0, 0, 1]])
    n = frame.size
    pix_to_grid = np.array([[2 / n, 0, -1], [0, 2 / n, -1], [0, 0, 1]])
    return pix_to_grid @ frame.matrix @ denorm
