#!/usr/bin/env bash
# A/B of periodic inputs on the UR5 SCA (same data, same budget, same seed). Resumable: rerun.
# Usage: BL=.venv/bin/boundary-learn tools/ur5_periodic_ab.sh [WORKDIR]   (~35 min on 2 cores)
set -euo pipefail
mkdir -p "${1:-/work/data/ur5_ab}"
cd "${1:-/work/data/ur5_ab}"
BL=${BL:-boundary-learn}
$BL sample self-collision --robot ur5 --n 600000 --strategy boundary --seed 10 --workers 2 --shard-size 50000 --out train || true
$BL sample self-collision --robot ur5 --n 200000 --strategy uniform --distances --seed 11 --workers 2 --shard-size 50000 --out utest || true
$BL sample self-collision --robot ur5 --n 100000 --strategy boundary --seed 12 --workers 2 --shard-size 50000 --out ntest || true
for P in auto none; do
  $BL train sca --data train --out sca_$P.npz --form classification --arch 128,128,64 --epochs 200 \
    --batch-size 8192 --lr 4e-3 --patience 60 --minutes 9 --seed 0 --uniform-test utest --near-test ntest \
    --device cpu --periodic $P --force > train_$P.log 2>&1 || true
  $BL evaluate sca_$P.npz --data utest --json > eval_$P.json 2>&1 || true
done
echo done > DONE
