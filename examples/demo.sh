#!/usr/bin/env bash
# The main job on a small built-in default: record a Meta-World dataset with the scripted expert,
# train awm_vla on it with lerobot-train, evaluate with lerobot-eval on unseen scenes and held-out
# phrasings (rationales written next to eval_info.json), then check and draw the rationales.
# Knobs (environment variables): TASK, EPISODES, STEPS, BATCH, EVAL_EPISODES, SIZE, OUT.
set -euo pipefail
cd "$(dirname "$0")/.."
export HF_HUB_OFFLINE=1 MUJOCO_GL="${MUJOCO_GL:-egl}" WANDB_MODE=disabled
TASK="${TASK:-button-press-topdown}"
EPISODES="${EPISODES:-30}"
STEPS="${STEPS:-400}"
BATCH="${BATCH:-32}"
EVAL_EPISODES="${EVAL_EPISODES:-10}"
SIZE="${SIZE:-96}"
OUT="${OUT:-outputs/demo}"
PY=.venv/bin/python
DATA="$OUT/data_${TASK}_${EPISODES}_${SIZE}px"

if [ ! -f "$DATA/meta/info.json" ]; then
    echo "== 1/5 recording $EPISODES expert episodes of $TASK into $DATA"
    $PY -m lerobot_awm.envs.recording --suite "metaworld:$TASK" --episodes-per-task "$EPISODES" \
        --root "$DATA" --repo-id "local/awm_demo_$TASK" --render-size "$SIZE"
else
    echo "== 1/5 reusing the dataset in $DATA"
fi

echo "== 2/5 lerobot-train --policy.type=awm_vla ($STEPS steps, batch $BATCH)"
rm -rf "$OUT/train"
.venv/bin/lerobot-train --policy.type=awm_vla --policy.device=cpu --policy.push_to_hub=false \
    --dataset.repo_id="local/awm_demo_$TASK" --dataset.root="$DATA" --output_dir="$OUT/train" \
    --steps="$STEPS" --batch_size="$BATCH" --num_workers=2 --save_freq="$STEPS" --log_freq=50 \
    --wandb.enable=false --seed=0

echo "== 3/5 lerobot-eval on $EVAL_EPISODES unseen scenes with held-out phrasings"
rm -rf "$OUT/eval"
.venv/bin/lerobot-eval --policy.path="$OUT/train/checkpoints/last/pretrained_model" --policy.device=cpu \
    --env.type=awm_metaworld --env.task="$TASK" --env.instruction_split=heldout --env.render_size="$SIZE" \
    --policy.rationale_dir="$OUT/eval/rationales" \
    --eval.n_episodes="$EVAL_EPISODES" --eval.batch_size=1 --eval.use_async_envs=false --output_dir="$OUT/eval"

echo "== 4/5 result"
$PY - "$OUT/eval/eval_info.json" <<'PYEOF'
import json, sys
info = json.load(open(sys.argv[1]))
overall = info["overall"]
print(f"success {overall['pc_success']:.1f}% over {overall['n_episodes']} episodes; eval_info: {sys.argv[1]}")
PYEOF
ls "$OUT/eval/rationales" | head -3

echo "== 5/5 rationales checked against the real future, drawn on rollout frames"
rm -rf "$OUT/explain"
$PY -m lerobot_awm.explain --policy-path "$OUT/train/checkpoints/last/pretrained_model" \
    --suite "metaworld:$TASK" --episodes 2 --out "$OUT/explain"
$PY - "$OUT/explain/rationales_000.json" <<'PYEOF'
import json, sys
chunks = json.load(open(sys.argv[1]))["chunks"]
for chunk in chunks[:4]:
    print(f"step {chunk['step']:3d}: {chunk['rationale']['sentence']}")
PYEOF
echo "drawn rationales: $OUT/explain/rationale_000.png"
