"""Hand-written result rows for the report tests (no training)."""

from c3dm.spec import drop_inapplicable, resolve


def make_row(run_id: str, spec: dict, outcomes, status: str = "succeeded", **metrics) -> dict:
    """A finished (or, with ``status``, unfinished) run whose episodes succeed per
    ``outcomes`` (a list of 0/1)."""
    resolved = resolve(drop_inapplicable(spec))
    if status != "succeeded":
        return {"run_id": run_id, "status": status, "spec": resolved, "metrics": None,
                "episodes": None}
    eps = [{"seed": 10**15 + i, "success": bool(o), "reward": float(o), "steps": 1,
            "pick_pos_err_cm": 1.0 + i, "infer_ms": 5.0} for i, o in enumerate(outcomes)]
    n, k = len(outcomes), int(sum(outcomes))
    m = {"success_rate": k / n, "successes": k, "episodes": n, "success_ci95": [0.0, 1.0],
         "mean_reward": k / n, "pick_pos_err_cm": sum(e["pick_pos_err_cm"] for e in eps) / n,
         "train_seconds": 10.0, **metrics}
    return {"run_id": run_id, "status": status, "spec": resolved, "metrics": m,
            "episodes": eps, "train": [{"epoch": e, "loss": 1.0 / e, "seconds": e}
                                       for e in range(1, 6)],
            "artifacts_url": f"/runs/{run_id}/artifacts/"}


def outcomes(k: int, n: int) -> list[int]:
    return [1] * k + [0] * (n - k)
