#!/bin/bash
# The CPU learning study of docs/results.md (issue 12): DP, ISP-SO(2) and ISP-SO(3) at their `cpu`
# presets on lift, stack_d1 and square_d2, 50 and 100 demos, training seeds 0-2, 1,250 steps each.
# Run from the repository root; re-run the same command to continue a stopped study (finished cells
# are skipped). Extra arguments are frame rotations: bash benchmarks/cpu_study.sh z:45 z:30 x:90,y:90
# A sub-grid with the same training settings (a new OUT), e.g. DP at ISP's wall time:
#   ISP_STUDY_OUT=runs/dp_5000 ISP_STUDY_METHODS=diffusion_policy:cpu ISP_STUDY_TASKS=lift \
#   ISP_STUDY_DEMOS=50 ISP_STUDY_STEPS=5000 bash benchmarks/cpu_study.sh
# (ISP_STUDY_SEEDS picks the training seeds, default 0 1 2.) Only a part of the grid (to split the
# study between machines or sessions; OUT's table then holds that part):
#   ISP_STUDY_ONLY='stack_d1-100d-*-s0 square_d2-*-s1' bash benchmarks/cpu_study.sh
set -euo pipefail
OUT=${ISP_STUDY_OUT:-runs/cpu_study}
read -ra ONLY <<< "${ISP_STUDY_ONLY:-}"
exec .venv/bin/isp study --out "$OUT" \
  --methods ${ISP_STUDY_METHODS:-diffusion_policy:cpu isp_so2:cpu isp_so3:cpu} \
  --tasks ${ISP_STUDY_TASKS:-lift stack_d1 square_d2} --demos ${ISP_STUDY_DEMOS:-50 100} --seeds ${ISP_STUDY_SEEDS:-0 1 2} \
  --steps ${ISP_STUDY_STEPS:-1250} --image-size 96 --eval-every 100000 --episodes 50 --workers 2 \
  train.batch_size=32 train.lr=1e-3 train.lr_scheduler=constant_with_warmup train.lr_warmup_steps=30 \
  train.num_workers=0 train.checkpoint_every=5 train.eval_videos=0 train.log_every=5 train.action_error_every=2 \
  data.val_fraction=0.1 data.rotation_augmentation=false data.camera_crop=48 \
  ${ONLY[@]:+--only "${ONLY[@]}"} ${@:+--frame-rotations "$@"}
