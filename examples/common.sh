# Sourced by examples/demo.sh: the small built-in default and its lerobot-train / lerobot-eval calls
# (lerobot_awm.experiments runs the same CLIs for side-by-side comparisons).
# Knobs (environment variables): TASK, EPISODES, STEPS, BATCH, EVAL_EPISODES, SIZE, OUT.
export HF_HUB_OFFLINE=1 MUJOCO_GL="${MUJOCO_GL:-egl}" WANDB_MODE=disabled
# Datasets are read through lerobot_awm's in-memory frame table (lerobot_awm/utils/frame_cache.py).
export LEROBOT_AWM_FRAME_CACHE="${LEROBOT_AWM_FRAME_CACHE:-1}"
TASK="${TASK:-button-press-topdown}"
EPISODES="${EPISODES:-30}"
STEPS="${STEPS:-400}"
BATCH="${BATCH:-32}"
EVAL_EPISODES="${EVAL_EPISODES:-50}"
SIZE="${SIZE:-96}"
OUT="${OUT:-outputs/demo}"
DATA="$OUT/data_${TASK}_${EPISODES}_${SIZE}px"

train_policy() {  # policy type, output dir, training seed, extra --policy.* flags...
    local type="$1" dir="$2" seed="$3"; shift 3
    rm -rf "$dir"
    .venv/bin/lerobot-train --policy.type="$type" "$@" --policy.device=cpu --policy.push_to_hub=false \
        --dataset.repo_id="local/awm_demo_$TASK" --dataset.root="$DATA" --output_dir="$dir" \
        --steps="$STEPS" --batch_size="$BATCH" --num_workers=2 --save_freq="$STEPS" \
        --log_freq="${LOG_FREQ:-50}" \
        --wandb.enable=false --seed="$seed"
}

eval_policy() {  # checkpoint dir (pretrained_model), output dir, extra flags...: EVAL_EPISODES unseen scenes
    local checkpoint="$1" dir="$2"; shift 2
    rm -rf "$dir"
    .venv/bin/lerobot-eval --policy.path="$checkpoint" --policy.device=cpu "$@" \
        --env.type=awm_metaworld --env.task="$TASK" --env.instruction_split=heldout --env.render_size="$SIZE" \
        --eval.n_episodes="$EVAL_EPISODES" --eval.batch_size=1 --eval.use_async_envs=false --output_dir="$dir"
}
