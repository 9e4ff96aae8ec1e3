#!/usr/bin/env bash
# Make the robust policy (policies/robust.npz) on the `robust` preset's task: DAgger from the
# relaxed-hover baseline, then refinement stages through the simulator. These are the commands
# that made the shipped file (run there one by one, with other output directories; not yet as
# this one script), one after the other; their logged wall times are in policies/README.md.
# Usage: bash train/make_robust.sh [OUT_DIR]   (default runs/robust-make)
set -euo pipefail
out="${1:-runs/robust-make}"
common="refine_horizon=300 refine_chunk=10"
python -m quadjax.distill --teacher baseline --preset robust --out "$out/distill" \
    --iterations 30000 --beta_iterations 10000
# Stage 1: continuing flights and 64 fresh failures per step; keep its best evaluation.
python -m quadjax.refine --policy "$out/distill/distilled_policy.npz" --preset robust --iterations 1200 \
    --out "$out/stage1" --no_progress --set refine_transient_envs=64 refine_lr=1e-4 refine_envs=64 \
    refine_eval_every=5 $common
start="$out/stage1/refined_policy.npz"
# Stages 2-14 (and 15, below): each from the last iterate of the stage before. Columns: iterations, Huber scale
# (m), learning rate, share of vehicles at the box corners (param_corner_fraction), derivative
# passed through the PWM clip (refine_clip_gradient), fresh failures per step (refine_transient_envs,
# their term weighted 0.05; 0: continuing flights only).
stage=2
for spec in "300 0.25 5e-5 0 0 0" "600 0.25 5e-5 0 0 0" "600 0.05 5e-5 0 0 0" "600 0.05 5e-5 0 0 0" \
            "600 0.05 5e-5 0 0 0" "600 0.05 5e-5 0 0 0" \
            "600 0.05 5e-5 0.5 0 0" "600 0.05 1e-4 0.5 0.1 0" "600 0.05 1e-4 0.5 0.1 0" \
            "600 0.25 5e-5 1.0 0.1 0" "600 0.05 5e-5 0.25 0.1 0" \
            "300 0.05 2e-5 0.25 0.1 16" "600 0.05 2e-5 0.25 0.1 16"; do
    set -- $spec
    python -m quadjax.refine --policy "$start" --preset robust --iterations "$1" --out "$out/stage$stage" \
        --no_progress --set refine_transient_envs="$6" refine_transient_weight=0.05 refine_lr="$3" \
        refine_envs=128 refine_eval_every=10 refine_huber="$2" param_corner_fraction="$4" \
        refine_clip_gradient="$5" $common
    start="$out/stage$stage/refine_last_policy.npz"
    stage=$((stage + 1))
done
# Stage 15: as stage 14 at lr 5e-5, corners 30% of the vehicles and drawn more often light, with high
# inertia and low yaw drag (param_corner_high, per factor the chance of its high end: mass,
# inertia, k_thrust, k_torque, motor_tau, k_yaw), the corners the stages before still crashed.
python -m quadjax.refine --policy "$start" --preset robust --iterations 600 --out "$out/stage15" \
    --no_progress --set refine_transient_envs=16 refine_transient_weight=0.05 refine_lr=5e-5 \
    refine_envs=128 refine_eval_every=10 refine_huber=0.05 param_corner_fraction=0.3 \
    param_corner_high=0.2,0.8,0.5,0.5,0.5,0.2 refine_clip_gradient=0.1 $common
start="$out/stage15/refine_last_policy.npz"
echo "robust policy: $start"
