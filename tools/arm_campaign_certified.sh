#!/usr/bin/env bash
# Campaign target of issue 21 with models trained for minutes and certified (not seconds).
# Usage: tools/arm_campaign_certified.sh tiago|so101   (writes /work/data/arms/ARM; ~15 min each)
set -uo pipefail
R=$(python -c "from boundary_learn.robot.assets import example_robot_data_root as r; print(r() / 'robots')")
BL="nice -n 5 ${BL:-boundary-learn}"
arm=$1; shift
d=/work/data/arms/$arm; mkdir -p $d; cd $d
case $arm in
  tiago) $BL robot init --urdf $R/tiago_description/robots/tiago_no_hand.urdf --out $arm.toml --lock wheel_left_joint=0 --lock wheel_right_joint=0 --lock head_1_joint=0 --lock head_2_joint=0 --samples 2000 ;;
  so101) $BL robot init --urdf $R/so_arm_description/urdf/so101.urdf --out $arm.toml --lock gripper=0 --samples 2000 ;;
esac
P="--profile $arm.toml"
$BL sample self-collision $P --n 60000 --strategy boundary --seed 0 --workers 2 --shard-size 20000 --out sca
$BL sample jsdf $P --configs 300 --points-per-config 500 --seed 0 --workers 2 --out jsdf
$BL train sca $P --data sca --out sca.npz --arch 64,64,32 --epochs 60 --batch-size 2048 --minutes 4 --device cpu
$BL train jsdf $P --data jsdf --out jsdf.npz --epochs 40 --minutes 4 --device cpu
$BL certify sca.npz $P --n 4000 --seed 1 --workers 2 --n-uniform 20000 --n-near 0 --write --force
$BL certify jsdf.npz $P --n 5000 --seed 1 --workers 2 --write --force
$BL campaign $P --episodes 3 --seed 0 --sca-model sca.npz --jsdf-model jsdf.npz --json --out campaign --force > campaign.json
echo done
