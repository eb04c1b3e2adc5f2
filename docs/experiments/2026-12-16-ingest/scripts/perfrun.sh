#!/bin/bash
# usage: perfrun.sh TREE: perf record (4 s) the coordinator under split.py's 8-client event load
tree=$1 here=$(dirname "$(readlink -f "$0")")
cd "$tree"
PYTHONPATH=$tree /work/main/.venv/bin/python "$here/split.py" 1 &
drv=$!
for i in $(seq 1 100); do pid=$(pgrep -n -f "c3dm_cli serve --port 0 --data-dir /tmp/tmp"); [ -n "$pid" ] && break; sleep 0.1; done
sleep 1.5
timeout 4 perf record -F 999 -g -p "$pid" -o /tmp/perf-ingest.data >/dev/null 2>&1
wait $drv
perf report -i /tmp/perf-ingest.data --no-children --sort sym 2>/dev/null | grep -E "^ +[0-9.]+%" | head -8
