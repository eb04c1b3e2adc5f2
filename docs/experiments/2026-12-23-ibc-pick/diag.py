"""IBC diagnostic: on training and validation scenes, is the failure the energy model or the
search? `python diag.py MODEL.pt SPEC.json` (the spec the model was trained with) prints, per
split and DFO sample count, the median pick and place errors of the search's answer, how often
the answer's energy is below the oracle action's, and the share of uniform actions rated
below the oracle's; then, for the first 3 validation scenes, the energy along each active
action dimension with the others at the oracle's action: its range and where its minimum lies
(run from the repository root with MUJOCO_GL=egl)."""
import json
import sys
from pathlib import Path

import numpy as np
import torch

from c3dm.policies import load_policy
from c3dm.spec import resolve
from c3dm.vocab import task_info
from workers.evaluate import action_errors, make_env


def latent(pol, action: np.ndarray) -> torch.Tensor:
    """A world action (12,) as the energy model's input (1, action_dim)."""
    return pol.action_latent(torch.as_tensor(pol.space.normalize(action[None]),
                                             dtype=torch.float32))


def main(model: str, spec: str) -> dict:
    r = resolve(json.loads(Path(spec).read_text()))
    pol = load_policy(model)
    pol.eval()
    info = task_info(r["task"])
    env = make_env(r)
    gen = torch.Generator().manual_seed(0)
    out = {}
    for split, n in (("train", 30), ("validation", 25)):
        res = {s: [] for s in (1024, 16384)}
        below = []
        for i in range(n):
            obs, _ = env.reset(seed=info.splits.seed(split, 0, i))
            oracle = env.oracle_action()
            with torch.no_grad():
                emb = pol.encoder(pol.full_view(*pol.obs_tensors(obs)))
                e_oracle = pol._energy(emb, latent(pol, oracle)[:, None]).item()
                for s in res:
                    pol.cfg = pol.cfg.model_copy(update={"samples": s})
                    a = pol.predict(obs, generator=gen).action[0]
                    e_a = pol._energy(emb, latent(pol, a)[:, None]).item()
                    err = action_errors(pol.space, a, oracle, info.metres_per_unit)
                    res[s].append((err["pick_pos_err_cm"], err["place_pos_err_cm"],
                                   e_a < e_oracle))
                u = pol._uniform(1, 16384, gen)
                below.append(float((pol._energy(emb, u) < e_oracle).float().mean()))
        out[split] = {s: {"pick_cm_median": float(np.median([x[0] for x in v])),
                          "place_cm_median": float(np.median([x[1] for x in v])),
                          "search_beats_oracle_energy": float(np.mean([x[2] for x in v]))}
                      for s, v in res.items()}
        out[split]["uniform_below_oracle_energy"] = float(np.mean(below))
    out["probe"] = probe(pol, env, info)
    env.close()
    return out


NAMES = ("pick x", "pick y", "pick z", "pick yaw", "", "", "place x", "place y", "place z",
         "place yaw", "", "")


def probe(pol, env, info, scenes: int = 3) -> list[dict]:
    """The energy along each active dimension (201 values over [-1, 1], normalised), the other
    dimensions at the oracle's action: which dimensions the model tells apart."""
    rows = []
    grid = np.linspace(-1, 1, 201)
    for i in range(scenes):
        obs, _ = env.reset(seed=info.splits.seed("validation", 0, i))
        on = pol.space.normalize(env.oracle_action()[None])[0]
        with torch.no_grad():
            emb = pol.encoder(pol.full_view(*pol.obs_tensors(obs)))
            for dim in np.flatnonzero(pol.space.active):
                acts = np.repeat(on[None], len(grid), 0)
                acts[:, dim] = grid
                e = pol._energy(emb, pol.action_latent(
                    torch.as_tensor(acts, dtype=torch.float32))[None])[0].numpy()
                rows.append({"scene": i, "dim": NAMES[dim], "oracle": round(float(on[dim]), 3),
                             "argmin": round(float(grid[e.argmin()]), 3),
                             "energy_range": round(float(e.max() - e.min()), 2)})
    return rows


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1], sys.argv[2]), indent=1))
