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
# Stages 2-14 (and 15-29, below): each from the last iterate of the stage before. Columns: iterations, Huber scale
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
# Stages 16-26: focus stages. A share of the vehicles (param_focus_fraction) is drawn from a list of
# named vehicles (param_focus: the scenario report's labels; "mass1" is the nominal vehicle): the corners
# the stage before flew worst, their twins, and from stage 20 on the nominal vehicle, which keeps the
# nominal hover within 20% of paper_hover.npz. Stage 16 ran before param_focus existed, with the same
# distribution drawn by a script of its own (other random numbers); the others ran as written here.
focus_stage() {  # focus_stage STAGE FRACTION LIST [LEARNING_RATE]
    python -m quadjax.refine --policy "$start" --preset robust --iterations 600 --out "$out/stage$1" \
        --no_progress --set refine_transient_envs=16 refine_transient_weight=0.05 refine_lr="${4:-5e-5}" \
        refine_envs=128 refine_eval_every=10 refine_huber=0.05 refine_clip_gradient=0.1 param_corner_fraction=0.3 \
        param_focus_fraction="$2" param_focus="$3" $common
    start="$out/stage$1/refine_last_policy.npz"
}
focus_stage 16 0.4 "mass0.8_inertia1.2_kT0.8_kQ0.8_tau0.7_kyaw0.5,mass0.8_inertia1.2_kT0.8_kQ0.8_tau1.3_kyaw0.5,\
    mass0.8_inertia1.2_kT0.8_kQ1.2_tau0.7_kyaw0.5,mass0.8_inertia1.2_kT0.8_kQ1.2_tau1.3_kyaw0.5,\
    mass1.2_inertia0.8_kT1.2_kQ0.8_tau0.7_kyaw0.5,mass1.2_inertia0.8_kT1.2_kQ0.8_tau1.3_kyaw0.5,\
    mass1.2_inertia0.8_kT1.2_kQ1.2_tau0.7_kyaw0.5,mass1.2_inertia0.8_kT1.2_kQ1.2_tau1.3_kyaw0.5,\
    mass0.8_inertia0.8_kT1.2_kQ0.8_tau0.7_kyaw2,mass0.8_inertia0.8_kT1.2_kQ1.2_tau1.3_kyaw2"
focus_stage 17 0.4 "mass0.8_inertia1.2_kT0.8_kQ0.8_tau0.7_kyaw0.5,mass0.8_inertia1.2_kT0.8_kQ0.8_tau0.7_kyaw0.5,\
    mass1.2_inertia0.8_kT1.2_kQ0.8_tau0.7_kyaw0.5,mass0.8_inertia1.2_kT0.8_kQ0.8_tau1.3_kyaw0.5,\
    mass0.8_inertia1.2_kT0.8_kQ0.8_tau1.3_kyaw0.5,mass1.2_inertia0.8_kT1.2_kQ0.8_tau1.3_kyaw0.5,\
    mass0.8_inertia1.2_kT0.8_kQ1.2_tau0.7_kyaw0.5,mass0.8_inertia1.2_kT0.8_kQ1.2_tau0.7_kyaw0.5,\
    mass1.2_inertia0.8_kT1.2_kQ1.2_tau0.7_kyaw0.5,mass0.8_inertia1.2_kT0.8_kQ1.2_tau1.3_kyaw0.5,\
    mass0.8_inertia1.2_kT0.8_kQ1.2_tau1.3_kyaw0.5,mass1.2_inertia0.8_kT1.2_kQ1.2_tau1.3_kyaw0.5,\
    mass0.8_inertia1.2_kT1.2_kQ0.8_tau0.7_kyaw0.5,mass0.8_inertia1.2_kT1.2_kQ1.2_tau0.7_kyaw0.5,\
    mass0.8_inertia1.2_kT1.2_kQ1.2_tau1.3_kyaw0.5"
focus_stage 18 0.5 "mass0.8_inertia1.2_kT0.8_kQ0.8_tau0.7_kyaw0.5,mass0.8_inertia1.2_kT0.8_kQ0.8_tau0.7_kyaw0.5,\
    mass0.8_inertia1.2_kT0.8_kQ0.8_tau0.7_kyaw0.5,mass1.2_inertia0.8_kT1.2_kQ0.8_tau0.7_kyaw0.5,\
    mass0.8_inertia1.2_kT0.8_kQ0.8_tau1.3_kyaw0.5,mass0.8_inertia1.2_kT0.8_kQ0.8_tau1.3_kyaw0.5,\
    mass0.8_inertia1.2_kT0.8_kQ0.8_tau1.3_kyaw0.5,mass1.2_inertia0.8_kT1.2_kQ0.8_tau1.3_kyaw0.5,\
    mass0.8_inertia1.2_kT0.8_kQ1.2_tau0.7_kyaw0.5,mass0.8_inertia1.2_kT0.8_kQ1.2_tau0.7_kyaw0.5,\
    mass0.8_inertia1.2_kT0.8_kQ1.2_tau0.7_kyaw0.5,mass1.2_inertia0.8_kT1.2_kQ1.2_tau0.7_kyaw0.5,\
    mass0.8_inertia1.2_kT0.8_kQ1.2_tau1.3_kyaw0.5,mass0.8_inertia1.2_kT0.8_kQ1.2_tau1.3_kyaw0.5,\
    mass0.8_inertia1.2_kT0.8_kQ1.2_tau1.3_kyaw0.5,mass1.2_inertia0.8_kT1.2_kQ1.2_tau1.3_kyaw0.5,\
    mass0.8_inertia1.2_kT1.2_kQ0.8_tau0.7_kyaw0.5,mass0.8_inertia1.2_kT1.2_kQ1.2_tau0.7_kyaw0.5,\
    mass0.8_inertia1.2_kT1.2_kQ1.2_tau1.3_kyaw0.5"
focus_stage 19 0.5 "mass0.8_inertia0.8_kT1.2_kQ1.2_tau0.7_kyaw2,mass0.8_inertia1.2_kT0.8_kQ1.2_tau0.7_kyaw0.5,\
    mass0.8_inertia1.2_kT0.8_kQ1.2_tau1.3_kyaw0.5,mass0.8_inertia1.2_kT1.2_kQ0.8_tau1.3_kyaw2,\
    mass0.8_inertia1.2_kT1.2_kQ1.2_tau0.7_kyaw0.5,mass0.8_inertia1.2_kT1.2_kQ1.2_tau1.3_kyaw0.5,\
    mass0.8_inertia1.2_kT1.2_kQ1.2_tau1.3_kyaw2,mass1.2_inertia0.8_kT1.2_kQ1.2_tau0.7_kyaw0.5,\
    mass0.8_inertia1.2_kT0.8_kQ1.2_tau1.3_kyaw0.5,mass0.8_inertia1.2_kT0.8_kQ1.2_tau0.7_kyaw0.5,\
    mass0.8_inertia1.2_kT0.8_kQ0.8_tau0.7_kyaw0.5,mass0.8_inertia1.2_kT0.8_kQ0.8_tau1.3_kyaw0.5,\
    mass1.2_inertia0.8_kT1.2_kQ0.8_tau0.7_kyaw0.5,mass1.2_inertia0.8_kT1.2_kQ0.8_tau1.3_kyaw0.5,\
    mass1.2_inertia0.8_kT1.2_kQ1.2_tau1.3_kyaw0.5"
focus_stage 20 0.6 "mass0.8_inertia0.8_kT1.2_kQ0.8_tau1.3_kyaw2,mass0.8_inertia0.8_kT1.2_kQ1.2_tau0.7_kyaw2,\
    mass0.8_inertia1.2_kT0.8_kQ0.8_tau1.3_kyaw0.5,mass0.8_inertia1.2_kT0.8_kQ1.2_tau0.7_kyaw0.5,\
    mass0.8_inertia1.2_kT0.8_kQ1.2_tau1.3_kyaw0.5,mass0.8_inertia1.2_kT1.2_kQ0.8_tau1.3_kyaw2,\
    mass0.8_inertia1.2_kT1.2_kQ1.2_tau0.7_kyaw0.5,mass0.8_inertia1.2_kT1.2_kQ1.2_tau1.3_kyaw0.5,\
    mass0.8_inertia1.2_kT1.2_kQ1.2_tau1.3_kyaw2,mass1.2_inertia0.8_kT1.2_kQ1.2_tau0.7_kyaw0.5,\
    mass0.8_inertia1.2_kT0.8_kQ1.2_tau1.3_kyaw0.5,mass0.8_inertia1.2_kT0.8_kQ1.2_tau0.7_kyaw0.5,\
    mass0.8_inertia1.2_kT0.8_kQ0.8_tau0.7_kyaw0.5,mass1.2_inertia0.8_kT1.2_kQ0.8_tau0.7_kyaw0.5,\
    mass1.2_inertia0.8_kT1.2_kQ0.8_tau1.3_kyaw0.5,mass1.2_inertia0.8_kT1.2_kQ1.2_tau1.3_kyaw0.5,mass1,\
    mass1,mass1,mass1,mass1,mass1,mass1,mass1"
# Stages 21-26: the slow-motor light corner (mass x0.8, inertia x1.2, kT x0.8, kQ x1.2, tau x1.3,
# k_yaw x0.5), which every stage before crashed, with its heavy twin alone (21), then with the
# corners that stage flew worst and the nominal vehicle (22-26; each list extends the one before;
# from 25 on at a lower learning rate).
slow_light=mass0.8_inertia1.2_kT0.8_kQ1.2_tau1.3_kyaw0.5
slow_heavy=mass1.2_inertia0.8_kT1.2_kQ1.2_tau1.3_kyaw0.5
fast_light=mass0.8_inertia1.2_kT0.8_kQ1.2_tau0.7_kyaw0.5
fast_heavy=mass1.2_inertia0.8_kT1.2_kQ1.2_tau0.7_kyaw0.5
fast_heavy_inertia=mass1.2_inertia1.2_kT1.2_kQ1.2_tau0.7_kyaw0.5
light_high_kT=mass0.8_inertia1.2_kT1.2_kQ1.2_tau1.3_kyaw0.5
nominal8=mass1,mass1,mass1,mass1,mass1,mass1,mass1,mass1
focus_stage 21 1 "$slow_light,$slow_heavy"
list="$slow_light,$slow_light,$slow_light,$slow_light,$slow_light,$slow_light,$slow_heavy,$slow_heavy,\
$fast_heavy,$fast_heavy,$fast_heavy_inertia,$fast_light,$fast_light,mass0.8_inertia1.2_kT0.8_kQ0.8_tau1.3_kyaw0.5,\
mass0.8_inertia1.2_kT0.8_kQ0.8_tau0.7_kyaw0.5,mass0.8_inertia1.2_kT1.2_kQ0.8_tau1.3_kyaw2,\
mass0.8_inertia1.2_kT1.2_kQ0.8_tau0.7_kyaw2,mass0.8_inertia0.8_kT1.2_kQ0.8_tau0.7_kyaw2,\
mass0.8_inertia1.2_kT1.2_kQ0.8_tau1.3_kyaw0.5,$light_high_kT,mass0.8_inertia1.2_kT1.2_kQ1.2_tau1.3_kyaw2,\
mass1.2_inertia0.8_kT1.2_kQ0.8_tau0.7_kyaw0.5,mass1.2_inertia0.8_kT1.2_kQ0.8_tau1.3_kyaw0.5,$nominal8"
focus_stage 22 0.6 "$list"
list="$list,$nominal8"
focus_stage 23 0.6 "$list"
list="$list,$fast_light,$light_high_kT,$light_high_kT,$fast_heavy,$slow_light,$slow_light"
focus_stage 24 0.6 "$list"
list="$list,$fast_light,$fast_light,$fast_heavy,$fast_heavy,$fast_heavy_inertia,$fast_heavy_inertia"
focus_stage 25 0.6 "$list" 3e-5
list="$list,$slow_light,$slow_light,$slow_light,$slow_light,$nominal8"
focus_stage 26 0.6 "$list" 3e-5
# Stage 27: the four kQ x1.2, k_yaw x0.5 twins alone (light and heavy, slow and fast motors).
twins="$slow_light,$slow_heavy,$fast_light,$fast_heavy"
focus_stage 27 1 "$twins"
# Stages 28-29: 10 s windows (refine_horizon=1000, 64 vehicles) over 40 s flights, long enough to
# hold the slow oscillation that builds over 5-30 s at the slow light corner; the twins and the
# nominal vehicle (a third of the draws), in 29 also the light corners with kQ x0.8. Stage 29 is 30
# iterations: of a 300-iteration run's kept iterates (refine_keep_evaluated), the 30th was the first
# within both limits on the nominal hover and the light corners, and 30 iterations end there, to the bit.
long_stage() {  # long_stage STAGE ITERATIONS EVAL_EVERY LIST
    python -m quadjax.refine --policy "$start" --preset robust --iterations "$2" --out "$out/stage$1" \
        --no_progress --set refine_transient_envs=16 refine_transient_weight=0.05 refine_lr=2e-5 \
        refine_envs=64 refine_eval_every="$3" refine_huber=0.05 refine_clip_gradient=0.1 param_corner_fraction=0.3 \
        refine_horizon=1000 refine_episode_length=4000 refine_chunk=10 param_focus_fraction=1 param_focus="$4"
    start="$out/stage$1/refine_last_policy.npz"
}
long_stage 28 200 2 "$twins,mass1,mass1"
long_stage 29 30 3 "$twins,mass0.8_inertia1.2_kT0.8_kQ0.8_tau1.3_kyaw0.5,mass0.8_inertia1.2_kT0.8_kQ0.8_tau0.7_kyaw0.5,mass1,mass1"
echo "robust policy: $start"
