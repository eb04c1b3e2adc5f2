"""User and system CPU a request of the coordinator (``c3dm serve``, from /proc) and of this
client process, under the bench's event load: 8 keep-alive clients, one event a request, 5 s.

usage: PYTHONPATH=<tree> python split.py [ROUNDS]
"""
import json
import os
import sqlite3
import sys
import tempfile
import time
from pathlib import Path

from service import bench


def stat(pid: int) -> tuple[float, float]:
    with open(f"/proc/{pid}/stat") as f:
        rest = f.read().rsplit(")", 1)[1].split()
    tck = os.sysconf("SC_CLK_TCK")
    return int(rest[11]) / tck, int(rest[12]) / tck


def main(rounds: int) -> None:
    with tempfile.TemporaryDirectory() as d, bench._Server(Path(d) / "api", 0) as srv:
        srv.call("POST", "/sweeps", {"name": "b", "base": bench.TINY,
                                     "seeds": list(range(1000))})
        db = sqlite3.connect(Path(d) / "api" / "coordinator.db")
        with db:
            db.execute("UPDATE runs SET status = 'running', started_at = ? WHERE seq IN "
                       "(SELECT seq FROM runs ORDER BY seq LIMIT 100)", (time.time(),))
        running = [r[0] for r in db.execute("SELECT id FROM runs WHERE status = 'running'")]

        def post(conn, rng) -> bool:
            ev = {"events": [{"event": "progress", "stage": "train", "epoch": rng.randint(1, 9),
                              "epochs": 10, "loss": rng.random(), "t": time.time()}]}
            conn.request("POST", f"/runs/{rng.choice(running)}/events",
                         body=json.dumps(ev).encode(),
                         headers={"Content-Type": "application/json"})
            r = conn.getresponse()
            r.read()
            return r.status == 202

        for _ in range(rounds):
            u0, s0 = stat(srv.proc.pid)
            c0 = os.times()
            out = bench._load(srv, 8, 5.0, post)
            u1, s1 = stat(srv.proc.pid)
            c1 = os.times()
            n = out["requests"]
            print(f"{out['requests_per_s']:7.0f}/s  server user {1000 * (u1 - u0) / n:.3f} "
                  f"sys {1000 * (s1 - s0) / n:.3f} ms/req; client user "
                  f"{1000 * (c1.user - c0.user) / n:.3f} sys "
                  f"{1000 * (c1.system - c0.system) / n:.3f} ms/req; load "
                  f"{out['load_avg_1m']}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 2)
