"""Result rows (reports.results): from a run folder and back, finite numbers only, and a report
from rows alone that equals the report from the run folders."""

from __future__ import annotations

import json
import os

import pytest

from c3dm_cli import main
from reports.results import RowError, materialise, read_rows, rows_from_folder


def _folder(path, spec: dict, k: int, n: int, t: float = 1765890000.25):
    from c3dm.spec import resolve, run_key

    resolved = resolve(spec)
    key = run_key(resolved)
    path.mkdir(parents=True)
    (path / "spec.json").write_text(json.dumps(resolved))
    (path / "log.txt").write_text("started\n")
    eps = [{"seed": i, "success": i < k, "reward": float(i < k), "steps": 1,
            "pick_pos_err_cm": 1.0 + i, "infer_ms": 3.0} for i in range(n)]
    (path / "episodes.jsonl").write_text("".join(json.dumps(e) + "\n" for e in eps))
    metrics = {"success_rate": k / n, "successes": k, "episodes": n, "run_key": key,
               "pick_pos_err_cm": 1.0 + (n - 1) / 2, "success_ci95": [0.1, 0.9],
               "cache_keys": {"demos": "d" * 16, "model": "e" * 16, "eval": "f" * 16},
               "code_version": {"package": "0.1.0", "commit": None}}
    (path / "metrics.json").write_text(json.dumps(metrics))
    os.utime(path / "metrics.json", (t, t))
    return key


@pytest.fixture
def sweep(tmp_path):
    root = tmp_path / "sweep"
    for d in (True, False):
        for s in (0, 1, 2):
            _folder(root / f"d{int(d)}-s{s}", {"task": "synthetic", "drift": d, "seed": s},
                    3 + 2 * (not d) + s, 8)
    return root


def test_a_run_folder_gives_typed_rows_and_back(tmp_path):
    key = _folder(tmp_path / "run", {"task": "synthetic", "seed": 4}, 3, 5)
    res = rows_from_folder(tmp_path / "run")
    run = res.run
    assert (run.kind, run.run_key, run.episodes, run.created_at) == ("run", key, 5, 1765890000.25)
    assert run.stage_keys == {"demos": "d" * 16, "model": "e" * 16, "eval": "f" * 16}
    assert run.code_version.package == "0.1.0" and run.method_version is None
    assert [e.index for e in res.episodes] == list(range(5))
    assert res.episodes[2].episode["success"] is True
    materialise(res, tmp_path / "copy" / key)
    assert rows_from_folder(tmp_path / "copy" / key) == res  # created_at travels too
    text = "\n".join(res.lines()) + "\n"
    assert read_rows(text) == [res]
    lines = text.splitlines()
    with pytest.raises(RowError) as err:  # shuffled lines are fine; a missing episode is not
        read_rows("\n".join(lines[3:] + lines[:2]))
    assert err.value.details[0]["path"] == "lines[3].episodes"


def test_numbers_must_be_finite(tmp_path):
    _folder(tmp_path / "run", {"task": "synthetic"}, 1, 2)
    text = "\n".join(rows_from_folder(tmp_path / "run").lines())
    with pytest.raises(RowError) as err:
        read_rows(text.replace('"reward":1.0', '"reward":-1e400'))
    assert err.value.details == [{"path": "lines[1].episode.reward",
                                  "message": "must be a finite number, got -inf"}]
    metrics = tmp_path / "run" / "metrics.json"
    metrics.write_text(json.dumps({**json.loads(metrics.read_text()),
                                   "mean_reward": float("inf")}))  # json writes Infinity
    with pytest.raises(RowError) as err:
        rows_from_folder(tmp_path / "run")
    assert "not valid JSON" in err.value.details[0]["message"]


def test_report_from_rows_equals_report_from_folders(sweep, tmp_path):
    rows = tmp_path / "rows.jsonl"
    results = [rows_from_folder(p) for p in sorted(sweep.iterdir())]
    lines = [list(r.lines()) for r in results]  # run rows first, as an export writes them
    rows.write_text("".join(f"{x[0]}\n" for x in lines)
                    + "".join(f"{e}\n" for x in lines for e in x[1:]))
    assert main(["report", str(rows), "--out", str(tmp_path / "a"), "--name", "s"]) == 0
    assert main(["report", str(sweep), "--out", str(tmp_path / "b"), "--name", "s"]) == 0
    for name in ("report.md", "report.csv", "report.tex"):
        assert (tmp_path / "a" / name).read_text() == (tmp_path / "b" / name).read_text()
    docs = [json.loads((tmp_path / d / "report.json").read_text()) for d in "ab"]
    for doc in docs:
        doc["sweep"].pop("created")
    assert docs[0] == docs[1] and docs[0]["tables"][0]["cells"]
    # a run both in a folder and in a row file counts once
    assert main(["report", str(sweep), str(rows), "--out", str(tmp_path / "c"), "--name",
                 "s"]) == 0
    assert (tmp_path / "c" / "report.csv").read_text() == (tmp_path / "b" / "report.csv") \
        .read_text()


def test_report_names_a_bad_row_file(tmp_path, capsys):
    bad = tmp_path / "rows.jsonl"
    bad.write_text('{"kind": "run", "run_key": "abcdef12"}\n')
    assert main(["report", str(bad), "--out", str(tmp_path / "r")]) == 2
    assert "rows.jsonl: lines[0]." in capsys.readouterr().err


def test_rows_recorded_before_eval_depth_noise_read_as_it_would_have_resolved():
    """A spec recorded before the field (none in it) reads as ``none`` for depth and null
    for RGB: its cell is the new rows' cell at the default, and a noise axis shows it."""
    from c3dm.spec import resolve
    from reports.rows import cell_spec, spec_get, varying

    new = resolve({"task": "kitting-part", "observation": "depth"})
    old = {k: v for k, v in new.items() if k != "eval_depth_noise"}
    noisy = {**new, "eval_depth_noise": "camera"}
    assert spec_get(old, "eval_depth_noise") == "none" and cell_spec(old) == cell_spec(new)
    assert "eval_depth_noise" in varying([old, noisy]) and cell_spec(old) != cell_spec(noisy)
    rgb = resolve({"task": "kitting-part"})
    rgb_old = {k: v for k, v in rgb.items() if k != "eval_depth_noise"}
    assert spec_get(rgb_old, "eval_depth_noise") is None and cell_spec(rgb_old) == cell_spec(rgb)


def test_rows_recorded_before_a_keyless_setting_or_form_share_cells_with_later_rows():
    """``policy.precision`` (and ``zoom_space``) and ``task_form`` came after rows were
    recorded: a row without them reads as their default and lands in the same cell."""
    from c3dm.spec import resolve
    from reports.rows import cell_spec, spec_get

    new = resolve({"task": "kitting-part", "method": "c3dm"})
    old = {**{k: v for k, v in new.items() if k != "task_form"},
           "policy": {k: v for k, v in new["policy"].items()
                      if k not in ("precision", "zoom_space", "feature_size")}}
    assert cell_spec(old) == cell_spec(new)
    assert spec_get(old, "policy.precision") == "fp32" and spec_get(old, "task_form") == "strict"
    bf16 = {**new, "policy": {**new["policy"], "precision": "bf16"}}
    assert cell_spec(bf16) != cell_spec(new)
    prg = resolve({"task": "place-red-in-green"})
    assert spec_get({k: v for k, v in prg.items() if k != "task_form"}, "task_form") is None
