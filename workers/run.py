"""One run end to end: RunSpec -> demonstrations -> training -> evaluation -> a run folder.

:func:`execute` resolves the spec (:mod:`c3dm.spec`), then runs three cached stages
(:mod:`workers.cache`, keys from :func:`c3dm.spec.stage_keys`):

* **demos**: the oracle's demonstrations (an MCAP file, ``c3dm demos``'s format); the
  synthetic task draws its images in milliseconds and is not cached. Demonstrations of run
  seed ``s`` use episode seeds ``s * 10**6 ...``;
* **train**: the policy, with the normaliser and the resolved spec inside ``model.pt``, and
  the loss per epoch; a resumable checkpoint every ``max(1, epochs // 20)`` epochs, so a run
  killed in training continues from its last checkpoint;
* **eval**: ``eval_episodes`` held-out episodes with seeds ``10**15 + i`` (the same episodes
  for every run, so methods and seeds are compared on identical scenes; never a demo seed),
  or, with ``eval_split: validation``, ``2 * 10**15 + i`` (for choosing settings),
  one shot for pick-and-place tasks (``max_steps = 1``), the task's own horizon for pushing.

The run folder (``out``) gets ``spec.json``, ``metrics.json`` (written last: its presence
means the run succeeded), ``episodes.jsonl``, ``train.jsonl``, ``log.txt``, ``fixation.rrd``,
``fixation.png`` and ``rollouts.mcap``.

Progress events (``emit(event)``, one JSON object each; ``c3dm run`` prints them as JSON lines
when not on a terminal, the coordinator reads them):

* ``{"event": "stage", "stage": "demos"|"train"|"eval", "status": "start"|"cached"|"done"}``
* ``{"event": "progress", "stage": "demos", "episode": i, "episodes": n}``
* ``{"event": "progress", "stage": "train", "epoch": k, "epochs": n, "loss": x}``
* ``{"event": "progress", "stage": "eval", "episode": i, "episodes": n, "success_rate": r}``
* ``{"event": "done", "metrics": {...}}`` or ``{"event": "error", "message": "..."}``

Every event also has ``"t"`` (unix seconds) and ``"run"`` (the run key).
"""

from __future__ import annotations

import io
import json
import math
import time
import traceback
from collections.abc import Callable
from pathlib import Path

from c3dm.spec import resolve, run_key, stage_keys, task_policy_settings
from workers.cache import Cache, atomic_json, atomic_write, link_or_copy

DEMO_SEED_STRIDE = 10**6
EVAL_SEED0 = 10**15
VALIDATION_SEED0 = 2 * 10**15
RECORDED_EPISODES = 3  # episodes in fixation.rrd (the first one also in fixation.png)
SYNTHETIC_METRES_PER_UNIT = 0.25  # the synthetic [-1, 1]^2 world read as a 0.5 m table
# the files of an evaluation entry placed into the run folder (metrics.json is written there
# last, with this run's own fields added)
RUN_FILES = ("episodes.jsonl", "fixation.rrd", "fixation.png", "rollouts.mcap", "train.jsonl")
Emit = Callable[[dict], None]


class RunLog:
    """Human lines into ``log.txt`` and events to ``emit``, both stamped."""

    def __init__(self, out: Path, key: str, emit: Emit | None):
        self.key, self._emit = key, emit
        self._file = open(out / "log.txt", "a", buffering=1, encoding="utf-8")  # noqa: SIM115

    def line(self, message: str) -> None:
        self._file.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {message}\n")

    def event(self, **event) -> None:
        if self._emit is not None:
            self._emit({"t": round(time.time(), 3), "run": self.key, **event})

    def close(self) -> None:
        self._file.close()


def execute(spec: dict, out: str | Path, cache_root: str | Path,
            emit: Emit | None = None) -> dict:
    """Run ``spec`` (partial or resolved) into the folder ``out``; returns its metrics.

    Raises :class:`c3dm.spec.SpecError` for a bad spec (before anything is written) and lets
    other errors propagate after logging them to ``log.txt`` and emitting an ``error`` event.
    """
    resolved = resolve(spec)
    key, keys = run_key(resolved), stage_keys(resolved)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_json(out / "spec.json", resolved)
    log = RunLog(out, key, emit)
    log.line(f"run {key}: {json.dumps(resolved, sort_keys=True)}")
    t0 = time.perf_counter()
    try:
        metrics = _stages(resolved, key, keys, out, Cache(cache_root), log)
        metrics["wall_seconds"] = round(time.perf_counter() - t0, 3)
        atomic_json(out / "metrics.json", metrics)
        log.line(f"done in {metrics['wall_seconds']:.1f} s: success {metrics['success_rate']:.3f}"
                 f" over {metrics['episodes']} episodes")
        log.event(event="done", metrics=metrics)
        return metrics
    except BaseException as exc:
        log.line("failed:\n" + traceback.format_exc())
        log.event(event="error", message=f"{type(exc).__name__}: {exc}")
        raise
    finally:
        log.close()


def _stages(r: dict, key: str, keys: dict, out: Path, cache: Cache, log: RunLog) -> dict:
    from c3dm.train import set_threads

    threads = set_threads()
    log.line(f"torch threads: {threads}")
    entry, reused = cache.build("evals", keys["eval"],
                                lambda tmp: _evaluate_into(tmp, r, keys, cache, log))
    if reused:
        log.event(event="stage", stage="eval", status="cached")
        log.line(f"evaluation {keys['eval']} reused from the cache")
    for name in RUN_FILES:
        if (entry / name).exists():
            link_or_copy(entry / name, out / name)
    metrics = json.loads((entry / "metrics.json").read_text())
    metrics.update(run_key=key, evaluation_reused=reused)
    return metrics


def _evaluate_into(tmp: Path, r: dict, keys: dict, cache: Cache, log: RunLog) -> None:
    """Build the evaluation entry: demos and model (cached stages), then the rollouts."""
    from workers.evaluate import evaluate

    demos = _demos(r, keys["demos"], cache, log)
    policy, train_info, model_reused, model_dir = _model(r, keys["model"], demos, cache, log)
    link_or_copy(model_dir / "train.jsonl", tmp / "train.jsonl")
    log.event(event="stage", stage="eval", status="start")
    seed0 = EVAL_SEED0 if r["eval_split"] == "test" else VALIDATION_SEED0
    result = evaluate(policy, r, tmp, seed0, RECORDED_EPISODES,
                      SYNTHETIC_METRES_PER_UNIT, log)
    log.event(event="stage", stage="eval", status="done")
    metrics = {
        **result,
        "train_seconds": train_info["seconds"], "train_images_per_s": train_info["images_per_s"],
        "train_steps": train_info["steps"], "final_loss": train_info["loss_last"],
        "demos_used": len(demos), "model_reused": model_reused, "cache_keys": keys,
    }
    atomic_json(tmp / "metrics.json", metrics)


def _demos(r: dict, key: str, cache: Cache, log: RunLog):
    seed0 = r["seed"] * DEMO_SEED_STRIDE
    if r["task"] == "synthetic":
        from c3dm.synthetic import make_demos

        log.event(event="stage", stage="demos", status="start")
        demos = make_demos(range(seed0, seed0 + r["demos"]), size=r["image_size"])
        log.event(event="stage", stage="demos", status="done")
        log.line(f"demos: {len(demos)} synthetic images, seeds {seed0}..")
        return demos
    from c3dm.sim.demos import read_demos, record_demos

    def fill(tmp: Path) -> None:
        log.event(event="stage", stage="demos", status="start")
        done = [0]

        def progress(_res) -> None:
            done[0] += 1
            log.event(event="progress", stage="demos", episode=done[0], episodes=r["demos"])

        options = {"distractors": r["distractors"]} if r["distractors"] else {}
        summary = record_demos(r["task"], r["backend"], r["demos"], seed0, tmp / "demos.mcap",
                               image_size=r["image_size"], progress=progress, **options)
        atomic_json(tmp / "summary.json", summary)
        log.event(event="stage", stage="demos", status="done")

    entry, reused = cache.build("demos", key, fill)
    if reused:
        log.event(event="stage", stage="demos", status="cached")
    demos = read_demos(entry / "demos.mcap", observation=r["observation"])
    log.line(f"demos {key}{' (reused)' if reused else ''}: {len(demos)} records")
    if len(demos) == 0:
        raise RuntimeError(f"the oracle produced no successful demonstration for {r['task']}")
    return demos


def policy_settings(r: dict) -> dict:
    """The policy config of a resolved spec (inference-only fields stay out), on top of the
    settings its task brings (:data:`c3dm.spec.TASK_POLICY_SETTINGS`)."""
    w = r["encoder_width"]
    settings = task_policy_settings(r["task"], r["method"])
    settings["widths"] = (w, 2 * w, 4 * w, 8 * w)
    if r["method"] == "c3dm":
        settings.update(constrain=r["constrain"], drift=r["drift"])
        if r["zoom_ratio"] is not None:  # null for the mask variant
            settings["zoom_ratio"] = r["zoom_ratio"]
    if r["noisy_samples"] is not None:
        settings.update(schedule=r["schedule"], noise_samples=r["noisy_samples"])
    return settings


def _model(r: dict, key: str, demos, cache: Cache, log: RunLog):
    import torch

    from c3dm.policies import load_policy, make_policy
    from c3dm.spec import MODEL_FIELDS
    from c3dm.train import Trainer, steps_per_epoch

    def fill(tmp: Path) -> None:
        log.event(event="stage", stage="train", status="start")
        torch.manual_seed(r["seed"])
        policy = make_policy(r["method"], demos.space, demos.frame, demos.image.shape[-1],
                             **policy_settings(r))
        per_epoch = steps_per_epoch(len(demos), r["batch_size"])
        epochs = r["epochs"]
        trainer = Trainer(policy, demos, epochs * per_epoch, r["batch_size"], r["lr"],
                          r["seed"], epoch_steps=per_epoch)
        ckpt = cache.partial("models", key) / "checkpoint.pt"
        rows: list[dict] = []
        if ckpt.exists():
            state = torch.load(ckpt, map_location="cpu", weights_only=False)
            trainer.load_state_dict(state["trainer"])
            rows = state["epochs"]
            log.line(f"resumed training from epoch {len(rows)}/{epochs} ({ckpt})")
            log.event(event="stage", stage="train", status="resumed", epoch=len(rows))
        every = max(1, epochs // 20)

        def on_epoch(epoch: int, n: int, loss: float) -> None:
            rows.append({"epoch": epoch, "loss": loss, "seconds": round(trainer.seconds, 3)})
            log.event(event="progress", stage="train", epoch=epoch, epochs=n, loss=loss)
            if epoch % every == 0 or epoch == n:
                buf = io.BytesIO()
                torch.save({"trainer": trainer.state_dict(), "epochs": rows}, buf)
                atomic_write(ckpt, buf.getvalue())
            if epoch % max(1, n // 10) == 0:
                log.line(f"epoch {epoch}/{n}: loss {loss:.4f}, {trainer.seconds:.0f} s")

        stats = trainer.run(progress=False, on_epoch=on_epoch)
        stats.pop("losses")
        model_spec = {f: r[f] for f in MODEL_FIELDS}
        policy.save(tmp / "model.pt", extra={"spec": model_spec, "train": stats})
        atomic_write(tmp / "train.jsonl", "".join(json.dumps(row) + "\n" for row in rows))
        atomic_json(tmp / "train.json", stats)
        log.event(event="stage", stage="train", status="done")

    entry, reused = cache.build("models", key, fill)
    if reused:
        log.event(event="stage", stage="train", status="cached")
        log.line(f"model {key} reused from the cache")
    info = json.loads((entry / "train.json").read_text())
    policy = load_policy(entry / "model.pt")
    if not math.isfinite(info["loss_last"]):
        raise RuntimeError(f"training diverged: final loss {info['loss_last']}")
    return policy, info, reused, entry
