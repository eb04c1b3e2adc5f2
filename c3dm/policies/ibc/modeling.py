"""Implicit BC (Florence et al.): an energy model E(o, a) trained with InfoNCE against uniform
counter-examples, actions found by derivative-free optimisation.

Training: for each image, the demonstrated action and ``negatives`` (default 256)
counter-examples, drawn uniformly within the sampling bounds (active dimensions only; ``bounds``:
the action space's, or the demonstrations' range per latent dimension widened by
:data:`BOUNDARY_BUFFER` of it each side, IBC's published recipe) or, for the fraction
``dfo_negatives`` of them, found by the DFO search below on the current model (IBC's
``fraction_dfo_samples``: hard negatives, the wrong actions the model rates best); of the
uniform ones, the fraction ``pose_negatives`` draws only the pick or only the place and keeps
the other pose at the demonstration's (not in IBC: with joint draws the easiest pose alone
tells a counter-example apart, and the energy need not depend on the other); the loss is
the cross-entropy of softmax(-E) picking the demonstration (the training search is fixed at
IBC's defaults, :data:`TRAIN_DFO`). Inference (IBC's DFO): ``samples`` uniform candidates,
``iters`` rounds of resampling by softmax(-E) and Gaussian perturbation whose scale starts at
``noise0`` (normalised units) and shrinks by ``shrink`` each round; the lowest-energy candidate
is returned.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from c3dm.nets import SkipMLP
from c3dm.policies.base import Policy, PolicyOutput
from c3dm.policies.ibc.configuration import IBCSettings

# the search that finds hard negatives in training: IBC's defaults (3 rounds, 0.33, 0.5), fixed,
# so that the search settings (inference only, out of the model's key) cannot change a model
TRAIN_DFO = (3, 0.33, 0.5)
BOUNDARY_BUFFER = 0.05  # IBC's uniform_boundary_buffer: of each dimension's demonstrated range


class IBCPolicy(Policy):
    name = "ibc"

    def __init__(self, space, frame, cfg: IBCSettings, in_ch):
        super().__init__(space, frame, cfg, in_ch)
        self.energy = SkipMLP(cfg.embed + self.action_dim, 1, cfg.hidden)
        # the sampling bounds in latent units, kept in the checkpoint (set_image_stats)
        self.register_buffer("sample_lo", -torch.ones(self.action_dim))
        self.register_buffer("sample_hi", torch.ones(self.action_dim))

    def load_state_dict(self, state, strict: bool = True, assign: bool = False):
        """A model saved before the sampling bounds existed drew over the space's bounds,
        which is what [-1, 1] computes: its checkpoints and cached models load as they were."""
        state = dict(state)
        state.setdefault("sample_lo", -torch.ones(self.action_dim))
        state.setdefault("sample_hi", torch.ones(self.action_dim))
        return super().load_state_dict(state, strict=strict, assign=assign)

    def set_image_stats(self, demos) -> None:
        """Image statistics, and with ``bounds: data`` the demonstrations' range per latent
        dimension (unaugmented), widened by :data:`BOUNDARY_BUFFER` of it each side: where the
        counter-examples and the search's candidates are drawn. A dimension the demonstrations
        hold constant (place-red-in-green's pick and place heights) is then never a way to tell
        a counter-example from the demonstration."""
        super().set_image_stats(demos)
        if self.cfg.bounds == "data":
            a = torch.as_tensor(self.space.normalize(np.asarray(demos.action, np.float64)),
                                dtype=torch.float32)
            z = self.action_latent(a)
            lo, hi = z.min(0).values, z.max(0).values
            pad = BOUNDARY_BUFFER * (hi - lo)
            self.sample_lo.copy_((lo - pad).clamp(-1, 1))
            self.sample_hi.copy_((hi + pad).clamp(-1, 1))

    def _energy(self, emb: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """emb (B, E), latent actions (B, M, action_dim) -> energies (B, M)."""
        b, m, _ = actions.shape
        x = torch.cat([emb[:, None].expand(b, m, emb.shape[1]), actions], -1)
        return self.energy(x).squeeze(-1)

    def _uniform(self, b: int, m: int, generator) -> torch.Tensor:
        u = torch.rand(b, m, self.action_dim, generator=generator)
        return (self.sample_lo + u * (self.sample_hi - self.sample_lo)) * self.latent_active

    def compute_loss(self, batch: dict, generator: torch.Generator | None = None) -> torch.Tensor:
        rot, action = self.augment(batch["action"], generator)
        emb = self.encoder(self.full_view(batch["image_hr"], batch["background"], rot))
        b = action.shape[0]
        n_dfo = round(self.cfg.dfo_negatives * self.cfg.negatives)
        z = self.action_latent(action)
        negatives = self._uniform(b, self.cfg.negatives - n_dfo, generator)
        n_pose = round(self.cfg.pose_negatives * negatives.shape[1])
        if n_pose:
            negatives = torch.cat([self._one_pose(z, negatives[:, :n_pose], generator),
                                   negatives[:, n_pose:]], 1)
        if n_dfo:
            with torch.no_grad():
                hard = self._search(emb, n_dfo, generator, *TRAIN_DFO)
            negatives = torch.cat([negatives, hard], 1)
        cands = torch.cat([z[:, None], negatives], 1)
        logits = -self._energy(emb, cands) / self.cfg.temperature
        return F.cross_entropy(logits, torch.zeros(b, dtype=torch.long))

    def _one_pose(self, z: torch.Tensor, draws: torch.Tensor, generator) -> torch.Tensor:
        """Uniform draws ``(B, M, action_dim)`` with the pick or the place (each with
        probability 1/2) set back to the demonstration's latent ``z`` ``(B, action_dim)``."""
        b, m, _ = draws.shape
        keep_pick = torch.rand(b, m, 1, generator=generator) < 0.5
        pick = torch.arange(self.action_dim) < self.pose_dim  # the latent is (pick, place)
        keep = torch.where(keep_pick, pick, ~pick)
        return torch.where(keep, z[:, None].expand_as(draws), draws)

    def _search(self, emb: torch.Tensor, m: int, generator, iters: int, noise: float,
                shrink: float) -> torch.Tensor:
        """IBC's DFO: ``m`` uniform candidates per image, resampled by softmax(-E) and
        perturbed ``iters`` times, the perturbation's scale ``noise`` shrinking by ``shrink``
        each round; returns the last candidates ``(B, m, action_dim)``."""
        b = emb.shape[0]
        cands = self._uniform(b, m, generator)
        for _ in range(iters):
            probs = torch.softmax(-self._energy(emb, cands) / self.cfg.temperature, 1)
            idx = torch.multinomial(probs, m, replacement=True, generator=generator)
            cands = torch.gather(cands, 1, idx[..., None].expand(b, m, self.action_dim))
            step = torch.randn(cands.shape, generator=generator) * self.latent_active
            cands = cands + noise * step
            cands = torch.maximum(torch.minimum(cands, self.sample_hi), self.sample_lo)
            noise *= shrink
        return cands

    @torch.no_grad()
    def predict(self, obs: dict, *, generator: torch.Generator | None = None,
                options: dict | None = None) -> PolicyOutput:
        self.eval()
        image_hr, background = self.obs_tensors(obs)
        emb = self.encoder(self.full_view(image_hr, background))
        b = emb.shape[0]
        cfg = self.cfg
        cands = self._search(emb, cfg.samples, generator, cfg.iters, cfg.noise0, cfg.shrink)
        best = self._energy(emb, cands).argmin(1)
        z = cands[torch.arange(b), best]
        return PolicyOutput(self.to_world(self.action_from_latent(z)), {})
