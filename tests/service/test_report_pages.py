"""The browsable pages, served by a real coordinator over real runs: headings, exports, offline
assets, and the report page loaded in headless Chromium."""

from __future__ import annotations

import os
import re
import shutil
import subprocess

import pytest
from svc_helpers import TINY, call, wait_for

pytestmark = pytest.mark.slow
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
HTML = {"Accept": "text/html,application/xhtml+xml"}


def _html(srv, path: str) -> str:
    status, headers, body = call(srv.base, "GET", path, headers=HTML)
    assert status == 200, (path, status)
    assert headers["Content-Type"].startswith("text/html")
    html = body.decode()
    # offline: no external asset of any kind
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:)?//""", html), path
    return html


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    from svc_helpers import ServerProcess

    srv = ServerProcess(tmp_path_factory.mktemp("pages") / "data", workers=2).start()
    spec = {"name": "pages", "base": TINY, "grid": {"method": ["c3dm", "conv-mlp"]},
            "seeds": [0], "report": {"rows": ["method", "constrain"]}}
    _, _, created = srv.post("/sweeps", spec, expect=201)
    srv.wait_sweep(created["id"], timeout=180)
    yield srv, created["id"]
    srv.stop()


def test_pages_of_a_finished_sweep(finished):
    srv, sweep_id = finished
    index = _html(srv, "/")
    assert "<h1" in index and sweep_id in index and "pages" in index
    report = _html(srv, f"/sweeps/{sweep_id}/report")
    for heading in ("Sweep pages", "Tables", "Plots", "Runs"):
        assert heading in report
    assert "<table" in report and "C3DM" in report and "Conv-MLP" in report
    run_id = srv.runs(sweep_id)[0]["id"]
    assert f"/runs/{run_id}" in report
    page = _html(srv, f"/runs/{run_id}")
    for heading in ("Metrics", "Loss curve", "Spec", "Artifacts"):
        assert heading in page
    assert f"/runs/{run_id}/artifacts/fixation.rrd" in page
    # JSON stays the default for the same route
    status, headers, body = call(srv.base, "GET", f"/runs/{run_id}")
    assert status == 200 and body["id"] == run_id
    for fmt, ctype in (("csv", "text/csv"), ("md", "text/markdown"),
                       ("tex", "application/x-tex"), ("json", "application/json")):
        status, headers, body = call(srv.base, "GET", f"/sweeps/{sweep_id}/report.{fmt}")
        assert status == 200 and headers["Content-Type"].startswith(ctype), fmt
    _, _, md = call(srv.base, "GET", f"/sweeps/{sweep_id}/report.md")
    assert "| C3DM |" in md.decode()
    status, _, err = call(srv.base, "GET", "/sweeps/sw_nope/report")
    assert status == 404 and err["error"]["code"] == "not_found"


def test_the_report_of_a_sweep_still_running(server):
    srv = server(workers=1)
    spec = {"name": "live", "base": {**TINY, "epochs": 3000}, "seeds": [0, 1]}
    _, _, created = srv.post("/sweeps", spec, expect=201)
    sid = created["id"]
    wait_for(lambda: srv.get(f"/sweeps/{sid}")["status"] == "running", 60, 0.2, "a run")
    report = _html(srv, f"/sweeps/{sid}/report")
    assert "Sweep live" in report and "running" in report
    assert 'http-equiv="refresh"' in report  # it updates itself while the sweep runs
    assert "Runs" in report
    srv.post(f"/sweeps/{sid}/cancel", expect=200)


@pytest.mark.skipif(CHROMIUM is None, reason="headless Chromium is not installed: "
                    "`apt-get install chromium` (Debian) to run this test")
def test_report_page_in_headless_chromium(finished, tmp_path):
    srv, sweep_id = finished
    url = f"{srv.base}/sweeps/{sweep_id}/report"
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update",
             "--disable-sync", f"--user-data-dir={tmp_path / 'profile'}",
             "--window-size=1280,2000"]
    env = {**os.environ, "HOME": str(tmp_path)}
    dom = subprocess.run([CHROMIUM, *flags, "--dump-dom", url], capture_output=True,
                         text=True, timeout=120, env=env).stdout
    assert "<table" in dom and "C3DM" in dom, dom[:500]
    shot = tmp_path / "report.png"
    subprocess.run([CHROMIUM, *flags, f"--screenshot={shot}", url], capture_output=True,
                   timeout=120, env=env)
    assert shot.is_file() and shot.stat().st_size > 10_000
