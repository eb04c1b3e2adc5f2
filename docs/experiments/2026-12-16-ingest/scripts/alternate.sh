#!/bin/bash
# usage: alternate.sh BASE_TREE NEW_TREE OUT_DIR [ROUNDS]: c3dm bench api --json on each tree
# alternately (the coordinator subprocess imports the tree through PYTHONPATH)
base=$1 new=$2 out=$3 n=${4:-3}
mkdir -p "$out"
for i in $(seq 1 "$n"); do
  for side in base new; do
    tree=$base; [ $side = new ] && tree=$new
    (cd "$tree" && PYTHONPATH=$tree /work/main/.venv/bin/python -m c3dm_cli bench api --json \
        --overhead-runs 0 --load-requests 0 > "$out/$side-$i.json" 2>/dev/null)
    echo "$side $i done $(cut -d' ' -f1-3 /proc/loadavg)"
  done
done
