"""A depth-sensor noise model for height maps: what a real camera would have shown.

Numpy only (plus OpenCV's area resize in :func:`noisy_views`). The simulators render exact
height maps; a real structured-light or stereo camera at ~1 m does not. A named model
(:data:`MODELS`, names in :data:`c3dm.vocab.DEPTH_NOISE`; ``"none"`` leaves the maps
untouched) corrupts the high-resolution height map in three steps, in this order:

1. **Gaussian noise on the distance** ``d = camera_height - h`` from the camera, with
   ``sigma(d) = sigma_1m * (d / 1 m) ** 2``: triangulating sensors' depth error grows with
   the square of the distance (``sigma_z = z**2 * sigma_disparity / (f * baseline)``).
2. **Dropout at depth edges**: a pixel is on an edge where the clean map's height varies by
   more than ``edge_step_m`` over its 3 x 3 neighbourhood (a step of several sigma: a real
   discontinuity, not noise); the edge is widened by ``edge_band_m`` on each side, and each
   pixel of that band is lost with probability ``edge_dropout``. A lost pixel gets
   ``fill_m``: 0, the table's height. A height map is a point cloud binned from above, and a
   bin no point falls in keeps its initial value; the Ravens/Transporter pipeline (which
   C3DM's follows) starts every bin at 0, so a camera's holes (the projector's shadow beside
   a step, mixed pixels at the silhouette) look like table.
3. **Quantisation** of the distance to ``quantum_m`` (sensors report whole millimetres: a
   ``uint16`` depth image in mm), then heights clipped to ``[0, max_height]`` (the
   observation space's range; the Ravens pipeline drops points below the table).

:func:`noisy_views` applies the model to the high-resolution render (1.95 mm a pixel at the
defaults: about a real camera's pixel footprint at 1 m) and derives the low-resolution map as
its area average, as the clean path does (both views show the same noisy geometry), then
quantises that too (a stored height map is whole millimetres at every size). The average is
taken before clipping at the table, so the low-resolution table reads 0 as it does clean (a
clipped average would lift it by ~0.6 mm, to 1 mm once quantised); in the high-resolution
map the clip leaves the table's pixels at 0, 1 or 2 mm (mean ~0.6 mm), as a real pipeline
that drops points below the table would. Random draws
come from the generator passed in; :func:`episode_rng` makes one from an episode's seed so
evaluation is reproducible and independent of the scene's own random stream.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from c3dm.vocab import DEPTH_NOISE

NOISE_SALT = 0xD3E9  # mixes the episode seed into a stream of its own (not the scene's)


@dataclass(frozen=True)
class DepthNoise:
    """One noise model's parameters (module docstring; metres)."""

    sigma_1m: float  # Gaussian sigma of the distance at 1 m; grows as (d / 1 m) ** 2
    edge_step_m: float  # a 3 x 3 height range above this is a depth edge
    edge_band_m: float  # the dropout band reaches this far either side of an edge
    edge_dropout: float  # probability that a band pixel is lost
    quantum_m: float  # the sensor's depth step
    fill_m: float = 0.0  # the height a lost pixel reads (the table: an empty bin)


MODELS: dict[str, DepthNoise] = {
    # A structured-light camera (RealSense D415 / Kinect v1 class) 1 m above the table:
    # ~1.5 mm sigma at 1 m (1-2 mm is the class's figure at that range), holes up to ~4 mm
    # wide beside steps over 1 cm, millimetre output.
    "camera": DepthNoise(sigma_1m=1.5e-3, edge_step_m=0.01, edge_band_m=2e-3,
                         edge_dropout=0.5, quantum_m=1e-3),
}
assert set(MODELS) == set(DEPTH_NOISE) - {"none"}, "c3dm.vocab.DEPTH_NOISE and MODELS differ"


def check_model(name: str) -> str:
    if name not in DEPTH_NOISE:
        raise ValueError(f"unknown depth noise {name!r}; valid depth noise models: "
                         f"{', '.join(DEPTH_NOISE)}")
    return name


def episode_rng(seed: int | None) -> np.random.Generator:
    """The noise generator of an episode: a function of its seed only (None: fresh entropy)."""
    if seed is None:
        return np.random.default_rng()
    return np.random.default_rng(np.random.SeedSequence([int(seed), NOISE_SALT]))


def edge_mask(height: np.ndarray, step_m: float, band_px: int = 0) -> np.ndarray:
    """Pixels (H, W) whose 3 x 3 neighbourhood's height range exceeds ``step_m``, widened by
    ``band_px`` pixels (a square neighbourhood) each side."""
    h = np.asarray(height, np.float32)
    if h.ndim == 3:
        h = h[..., 0]
    hi, lo = _window(h, 1, np.maximum), _window(h, 1, np.minimum)
    edge = (hi - lo) > step_m
    if band_px > 0:
        edge = _window(edge, band_px, np.logical_or)
    return edge


def _window(a: np.ndarray, r: int, op) -> np.ndarray:
    """``op`` reduced over the (2r+1)^2 neighbourhood of every pixel (edges replicated)."""
    p = np.pad(a, r, mode="edge")
    out = a.copy()
    n0, n1 = a.shape
    for dy in range(2 * r + 1):
        for dx in range(2 * r + 1):
            out = op(out, p[dy:dy + n0, dx:dx + n1])
    return out


def add_noise(height: np.ndarray, rng: np.random.Generator, model: str, *,
              metres_per_px: float, camera_height: float = 1.0,
              max_height: float | None = 1.0) -> np.ndarray:
    """``height`` (H, W) or (H, W, 1) float32 metres above the table, as the sensor ``model``
    would have measured it (module docstring); ``"none"`` returns it unchanged. Shape and
    dtype are kept. ``max_height=None``: not clipped (below the table stays negative)."""
    if check_model(model) == "none":
        return height
    flat = np.asarray(height)
    flat = flat[..., 0] if flat.ndim == 3 else flat
    band = edge_band(flat, model, metres_per_px)
    noisy = noise_with_band(flat, band, rng, model, camera_height=camera_height,
                            max_height=max_height)
    out = noisy[..., None] if np.ndim(height) == 3 else noisy
    return out.astype(np.asarray(height).dtype)


def edge_band(height: np.ndarray, model: str, metres_per_px: float) -> np.ndarray:
    """The pixels (H, W) of a clean map ``height`` (H, W) that the model's edge dropout may
    lose: its depth edges widened by ``edge_band_m``."""
    m = MODELS[check_model(model)]
    return edge_mask(height, m.edge_step_m, int(round(m.edge_band_m / metres_per_px)))


def noise_with_band(height: np.ndarray, band: np.ndarray, rng: np.random.Generator,
                    model: str, *, camera_height: float = 1.0,
                    max_height: float | None = 1.0) -> np.ndarray:
    """Steps 1-3 of the module docstring on clean heights of any shape (..., H, W), given
    their edge band (:func:`edge_band`, the same shape): float64. Used on one map by
    :func:`add_noise` and on a batch of training maps, whose bands are computed once
    (``c3dm.train``: ``train_depth_noise``)."""
    m = MODELS[check_model(model)]
    dist = camera_height - np.asarray(height, np.float64)
    dist = dist + rng.standard_normal(dist.shape) * (m.sigma_1m * dist**2)
    dist[band & (rng.random(dist.shape) < m.edge_dropout)] = camera_height - m.fill_m
    noisy = camera_height - np.round(dist / m.quantum_m) * m.quantum_m
    if max_height is not None:
        noisy = np.clip(noisy, 0.0, max_height)
    return noisy


def quantise(height: np.ndarray, model: str, camera_height: float = 1.0,
             max_height: float = 1.0) -> np.ndarray:
    """Heights on the sensor's depth grid (the distance from the camera in whole quanta),
    clipped to ``[0, max_height]``."""
    if check_model(model) == "none":
        return height
    q = MODELS[model].quantum_m
    d = np.round((camera_height - np.asarray(height, np.float64)) / q) * q
    return np.clip(camera_height - d, 0.0, max_height).astype(np.asarray(height).dtype)


def noisy_views(height_hr: np.ndarray, size: int, rng: np.random.Generator, model: str, *,
                metres_per_px: float, camera_height: float = 1.0,
                max_height: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """``(low (size, size), high)`` noisy height maps from one clean high-resolution map
    (H, H): the model on the high one, the low one its area average (of the measurement
    before clipping at the table, so the table's noise averages out rather than to a bias),
    quantised; both clipped to ``[0, max_height]``."""
    import cv2

    hr = add_noise(height_hr, rng, model, metres_per_px=metres_per_px,
                   camera_height=camera_height, max_height=None)
    low = cv2.resize(np.asarray(hr, np.float32), (size, size), interpolation=cv2.INTER_AREA)
    return (quantise(low, model, camera_height, max_height),
            np.clip(hr, 0.0, max_height).astype(hr.dtype))
