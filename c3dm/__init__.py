"""C3DM: constrained-context conditional diffusion models for imitation learning.

The research library of C3DM Lab: noising and schedules, context constraining (zoom, mask),
encoder and denoiser networks, policies, tasks, simulators, datasets, training and evaluation.
It never imports ``service``, ``workers`` or ``reports``.
"""

__version__ = "0.1.0"
