#!/usr/bin/env bash
# The main job on a small built-in default: record a Meta-World dataset with the scripted expert,
# train awm_vla on it with lerobot-train, evaluate with lerobot-eval on unseen scenes, show the result.
# Knobs (environment variables): TASK, EPISODES, STEPS, BATCH, EVAL_EPISODES, OUT.
set -euo pipefail
cd "$(dirname "$0")/.."
export HF_HUB_OFFLINE=1 MUJOCO_GL="${MUJOCO_GL:-egl}" WANDB_MODE=disabled
TASK="${TASK:-button-press-topdown}"
EPISODES="${EPISODES:-30}"
STEPS="${STEPS:-400}"
BATCH="${BATCH:-32}"
EVAL_EPISODES="${EVAL_EPISODES:-10}"
OUT="${OUT:-outputs/demo}"
PY=.venv/bin/python
DATA="$OUT/data_${TASK}_${EPISODES}"

if [ ! -f "$DATA/meta/info.json" ]; then
    echo "== 1/4 recording $EPISODES expert episodes of $TASK into $DATA"
    $PY -m lerobot_awm.envs.recording --suite "metaworld:$TASK" --episodes-per-task "$EPISODES" \
        --root "$DATA" --repo-id "local/awm_demo_$TASK"
else
    echo "== 1/4 reusing the dataset in $DATA"
fi

echo "== 2/4 lerobot-train --policy.type=awm_vla ($STEPS steps, batch $BATCH)"
rm -rf "$OUT/train"
.venv/bin/lerobot-train --policy.type=awm_vla --policy.device=cpu --policy.push_to_hub=false \
    --dataset.repo_id="local/awm_demo_$TASK" --dataset.root="$DATA" --output_dir="$OUT/train" \
    --steps="$STEPS" --batch_size="$BATCH" --num_workers=2 --save_freq="$STEPS" --log_freq=50 \
    --wandb.enable=false --seed=0

echo "== 3/4 lerobot-eval on $EVAL_EPISODES unseen scenes with held-out phrasings"
rm -rf "$OUT/eval"
.venv/bin/lerobot-eval --policy.path="$OUT/train/checkpoints/last/pretrained_model" --policy.device=cpu \
    --env.type=awm_metaworld --env.task="$TASK" --env.instruction_split=heldout \
    --eval.n_episodes="$EVAL_EPISODES" --eval.batch_size=1 --eval.use_async_envs=false --output_dir="$OUT/eval"

echo "== 4/4 result"
$PY - "$OUT/eval/eval_info.json" <<'PYEOF'
import json, sys
info = json.load(open(sys.argv[1]))
overall = info["overall"]
print(f"success {overall['pc_success']:.1f}% over {overall['n_episodes']} episodes; eval_info: {sys.argv[1]}")
PYEOF
