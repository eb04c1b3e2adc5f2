"""One run end to end: RunSpec -> demonstrations -> training -> evaluation -> a run folder.

:func:`execute` resolves the spec (:mod:`c3dm.spec`), then runs three cached stages
(:mod:`workers.cache`, keys from :func:`c3dm.spec.stage_keys`):

* **demos**: the oracle's demonstrations (an MCAP file, ``c3dm demos``'s format) on the task's
  training episodes for the run's seed (:class:`c3dm.vocab.SeedSplits`);
* **train**: the policy, with the normaliser and the resolved spec inside ``model.pt``, and
  the loss per epoch; a resumable checkpoint every ``max(1, epochs // 20)`` epochs, so a run
  killed in training continues from its last checkpoint;
* **eval**: ``eval_episodes`` episodes of the task's test split (the same episodes for every
  run, so methods and seeds are compared on identical scenes; never a demo seed) or, with
  ``eval_split: validation``, of its validation split (for choosing settings); one shot for
  pick-and-place tasks (``max_steps = 1``), the task's own horizon for pushing.

The run folder (``out``) gets ``spec.json``, ``metrics.json`` (written last: its presence
means the run succeeded), ``episodes.jsonl``, ``train.jsonl``, ``log.txt``, ``fixation.rrd``,
``fixation.png`` and ``rollouts.mcap``.

Progress events (``emit(event)``, one JSON object each; ``c3dm run`` prints them as JSON lines
when not on a terminal, the coordinator reads them) follow the typed schemas of
:mod:`c3dm.vocab` (``StageEvent``, ``ProgressEvent``, ``DoneEvent``, ``ErrorEvent``), as does
``metrics.json`` (``Metrics``); every event is checked against them before it is sent.

An ``error`` event's ``reason`` (:func:`error_code`) is ``diverged`` when the loss went
non-finite, ``no_space`` or ``out_of_memory`` for faults of the machine (the coordinator
retries those), else ``run_failed``. Under the coordinator (``$C3DM_HEARTBEAT_S`` set for a
local worker, the executor's setting for a Ray task) :func:`heartbeat` also sends
``{"event": "heartbeat", "t": ...}`` every that many seconds.
"""

from __future__ import annotations

import contextlib
import errno
import io
import json
import math
import subprocess
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path

from c3dm.methods import method
from c3dm.spec import SpecError, policy_settings, resolve, run_key, stage_keys
from c3dm.vocab import EVENT_TYPES, Metrics, task_info
from workers.cache import Cache, atomic_json, atomic_write, link_or_copy

RECORDED_EPISODES = 3  # episodes in fixation.rrd (the first one also in fixation.png)
# the files of an evaluation entry placed into the run folder (metrics.json is written there
# last, with this run's own fields added)
RUN_FILES = ("episodes.jsonl", "fixation.rrd", "fixation.png", "rollouts.mcap", "train.jsonl")
Emit = Callable[[dict], None]


def _code_version() -> dict:
    """The package's version and, in a git checkout of this repository, its commit (else null):
    ``metrics.json``'s ``code_version``, the code that computed an evaluation."""
    from c3dm import __version__

    root, out = Path(__file__).resolve().parents[1], None
    if (root / ".git").exists():
        with contextlib.suppress(OSError, subprocess.SubprocessError):
            out = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"],
                                 capture_output=True, text=True, timeout=10)
    commit = out.stdout.strip() if out is not None and out.returncode == 0 else ""
    return {"package": __version__, "commit": commit or None}


CODE_VERSION = _code_version()


class Diverged(RuntimeError):
    """Training's loss went non-finite: the run fails for good (``reason: diverged``)."""


def error_code(exc: BaseException) -> str:
    """Why a run failed, as the coordinator classifies it (some codes are retried)."""
    if isinstance(exc, SpecError):
        return "invalid_spec"
    if isinstance(exc, Diverged):
        return "diverged"
    if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return "no_space"
    if isinstance(exc, MemoryError):
        return "out_of_memory"
    return "run_failed"


@contextlib.contextmanager
def heartbeat(emit: Emit, every: float | None):
    """While in the block, ``{"event": "heartbeat", "t": ...}`` every ``every`` seconds from a
    daemon thread (none when ``every`` is not positive), so the coordinator tells a hung worker
    (no heartbeat: the interpreter is stuck or stopped) from a slow one. ``emit`` must be
    safe to call from two threads."""
    stop = threading.Event()

    def beat() -> None:
        while not stop.wait(every):
            with contextlib.suppress(OSError, ValueError):
                emit({"event": "heartbeat", "t": round(time.time(), 3)})

    if every and every > 0:
        threading.Thread(target=beat, name="heartbeat", daemon=True).start()
    try:
        yield
    finally:
        stop.set()


class RunLog:
    """Human lines into ``log.txt`` and events to ``emit``, both stamped."""

    def __init__(self, out: Path, key: str, emit: Emit | None):
        self.key, self._emit = key, emit
        self._file = open(out / "log.txt", "a", buffering=1, encoding="utf-8")  # noqa: SIM115

    def line(self, message: str) -> None:
        self._file.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {message}\n")

    def event(self, **event) -> None:
        if self._emit is not None:
            event = {"t": round(time.time(), 3), "run": self.key, **event}
            EVENT_TYPES[event["event"]].model_validate(event)  # the producer keeps the schema
            self._emit(event)

    def close(self) -> None:
        self._file.close()


def execute(spec: dict, out: str | Path, cache_root: str | Path,
            emit: Emit | None = None, fresh_after: float | None = None) -> dict:
    """Run ``spec`` (partial or resolved) into the folder ``out``; returns its metrics.

    ``fresh_after`` (unix seconds; a forced run's creation time): reuse no stage entry built
    before it (:class:`workers.cache.Cache`): demos, training and evaluation run again.

    Raises :class:`c3dm.spec.SpecError` for a bad spec (before anything is written) and lets
    other errors propagate after logging them to ``log.txt`` and emitting an ``error`` event.
    """
    t0 = time.perf_counter()  # wall_seconds: the whole run but writing metrics.json
    resolved = resolve(spec)
    key, keys = run_key(resolved), stage_keys(resolved)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_json(out / "spec.json", resolved)
    log = RunLog(out, key, emit)
    log.line(f"run {key}: {json.dumps(resolved, sort_keys=True)}")
    if fresh_after is not None:
        log.line(f"fresh: no stage built before {fresh_after} is reused")
    try:
        metrics = _stages(resolved, key, keys, out, Cache(cache_root, fresh_after), log)
        metrics["wall_seconds"] = round(time.perf_counter() - t0, 3)
        Metrics.model_validate(metrics)
        atomic_json(out / "metrics.json", metrics)
        log.line(f"done in {metrics['wall_seconds']:.1f} s: success {metrics['success_rate']:.3f}"
                 f" over {metrics['episodes']} episodes")
        log.event(event="done", metrics=metrics)
        return metrics
    except BaseException as exc:
        log.line("failed:\n" + traceback.format_exc())
        log.event(event="error", reason=error_code(exc),
                  message=f"{type(exc).__name__}: {exc}"[:10_000])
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
    metrics.update(run_key=key, evaluation_reused=reused, fresh_after=cache.fresh_after)
    return metrics


def _evaluate_into(tmp: Path, r: dict, keys: dict, cache: Cache, log: RunLog) -> None:
    """Build the evaluation entry: demos and model (cached stages), then the rollouts."""
    from workers.evaluate import evaluate

    demos, demos_reused = _demos(r, keys["demos"], cache, log)
    policy, train_info, model_reused, model_dir = _model(r, keys["model"], demos, cache, log)
    link_or_copy(model_dir / "train.jsonl", tmp / "train.jsonl")
    log.event(event="stage", stage="eval", status="start")
    splits = task_info(r["task"]).splits
    seeds = splits.seeds(r["eval_split"], r["seed"], r["eval_episodes"])
    train_seeds = demos.meta["episode_seeds"] if task_info(r["task"]).train_score else []
    result = evaluate(policy, r, tmp, seeds, RECORDED_EPISODES, log, sorted(set(train_seeds)))
    log.event(event="stage", stage="eval", status="done")
    metrics = {
        **result, "method_version": method(r["method"]).version,
        "task_version": task_info(r["task"]).version,
        "train_seconds": train_info["seconds"], "train_images_per_s": train_info["images_per_s"],
        "train_steps": train_info["steps"], "final_loss": train_info["loss_last"],
        "demos_used": len(demos), "demos_reused": demos_reused, "model_reused": model_reused,
        "cache_keys": keys,
        "code_version": CODE_VERSION,
    }
    atomic_json(tmp / "metrics.json", metrics)


def _demos(r: dict, key: str, cache: Cache, log: RunLog):
    from c3dm.episodes import read_demos, record_demos

    seed0 = task_info(r["task"]).splits.seed("train", r["seed"], 0)

    def fill(tmp: Path) -> None:
        log.event(event="stage", stage="demos", status="start")
        done = [0]

        def progress(_res) -> None:
            done[0] += 1
            log.event(event="progress", stage="demos", episode=done[0], episodes=r["demos"])

        summary = record_demos(r["task"], r["demos"], seed0, tmp / "demos.mcap",
                               backend=r["backend"], image_size=r["image_size"],
                               distractors=r["distractors"], form=r.get("task_form"),
                               physics=r.get("physics"), progress=progress)
        atomic_json(tmp / "summary.json", summary)
        log.event(event="stage", stage="demos", status="done")

    entry, reused = cache.build("demos", key, fill)
    if reused:
        log.event(event="stage", stage="demos", status="cached")
    demos = read_demos(entry / "demos.mcap", observation=r["observation"])
    log.line(f"demos {key}{' (reused)' if reused else ''}: {len(demos)} records")
    if len(demos) == 0:
        raise RuntimeError(f"the oracle produced no successful demonstration for {r['task']}")
    return demos, reused


def _model(r: dict, key: str, demos, cache: Cache, log: RunLog):
    import torch

    from c3dm.policies import load_policy, make_policy
    from c3dm.spec import MODEL_FIELDS
    from c3dm.train import Trainer, steps_per_epoch

    def fill(tmp: Path) -> None:
        log.event(event="stage", stage="train", status="start")
        torch.manual_seed(r["seed"])
        policy = make_policy(r["method"], demos.space, demos.frame, demos.image.shape[-1],
                             policy_settings(r))
        per_epoch = steps_per_epoch(len(demos), r["batch_size"])
        epochs = r["epochs"]
        trainer = Trainer(policy, demos, epochs * per_epoch, r["batch_size"], r["lr"],
                          r["seed"], epoch_steps=per_epoch,
                          depth_noise=r.get("train_depth_noise") or "none")
        ckpt = cache.partial("models", key) / "checkpoint.pt"
        rows: list[dict] = []
        if ckpt.exists() and cache.fresh(ckpt):
            state = torch.load(ckpt, map_location="cpu", weights_only=False)
            trainer.load_state_dict(state["trainer"])
            rows = state["epochs"]
            log.line(f"resumed training from epoch {len(rows)}/{epochs} ({ckpt})")
            log.event(event="stage", stage="train", status="resumed", epoch=len(rows))
        every = max(1, epochs // 20)

        def on_epoch(epoch: int, n: int, loss: float) -> None:
            if not math.isfinite(loss):
                raise Diverged(f"training diverged: loss {loss} at epoch {epoch}/{n}")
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
    policy.set_inference(policy_settings(r))  # the run's own search settings (IBC's DFO)
    if not math.isfinite(info["loss_last"]):
        raise Diverged(f"training diverged: final loss {info['loss_last']}")
    return policy, info, reused, entry
