#!/bin/bash
# kitting-part version 2: the measured-tolerance table's rows again (docs/tasks.md)
cd /work/main
for form in strict paper; do
  if [ $form = strict ]; then mm=2,3,4,5,6,8; else mm=15,18,19,20,22,25; fi
  for backend in pybullet mujoco; do
    for sa in pick:y pick:x place:x place:y; do
      st=${sa%%:*}; ax=${sa##*:}
      MUJOCO_GL=egl nice -n 5 .venv/bin/c3dm sim tolerance --task kitting-part --form $form --backend $backend \
        --distractors none --stage $st --axis $ax --offsets-mm $mm --seed 1 --episodes 3 --json 2>/dev/null | grep '^{' \
        > /work/scratch/s20/tol/$form-$backend-$st-$ax.json
    done
  done
done
echo done
