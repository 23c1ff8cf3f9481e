#!/usr/bin/env bash
# The main job on a small built-in default: record a Meta-World dataset with the scripted expert,
# train awm_vla on it with lerobot-train, evaluate with lerobot-eval on unseen scenes and held-out
# phrasings (rationales written next to eval_info.json), check and draw the rationales, and measure how much
# of the future the world model predicts on held-out expert episodes.
# Knobs (environment variables, examples/common.sh): TASK, EPISODES, STEPS, BATCH, EVAL_EPISODES, SIZE, OUT.
set -euo pipefail
cd "$(dirname "$0")/.."
source examples/common.sh
PY=.venv/bin/python
HELDOUT="$OUT/heldout_${TASK}_10_${SIZE}px"  # 10 expert episodes from training seeds 1000+ (never trained on)

if [ ! -f "$DATA/meta/info.json" ]; then
    echo "== 1/6 recording $EPISODES expert episodes of $TASK into $DATA"
    $PY -m lerobot_awm.envs.recording --suite "metaworld:$TASK" --episodes-per-task "$EPISODES" \
        --root "$DATA" --repo-id "local/awm_demo_$TASK" --render-size "$SIZE"
else
    echo "== 1/6 reusing the dataset in $DATA"
fi

echo "== 2/6 lerobot-train --policy.type=awm_vla ($STEPS steps, batch $BATCH)"
train_policy awm_vla "$OUT/train" 0

echo "== 3/6 lerobot-eval on $EVAL_EPISODES unseen scenes with held-out phrasings"
eval_policy "$OUT/train/checkpoints/last/pretrained_model" "$OUT/eval" --policy.rationale_dir="$OUT/eval/rationales"

echo "== 4/6 result"
$PY - "$OUT/eval/eval_info.json" <<'PYEOF'
import json, sys
info = json.load(open(sys.argv[1]))
overall = info["overall"]
print(f"success {overall['pc_success']:.1f}% over {overall['n_episodes']} episodes; eval_info: {sys.argv[1]}")
PYEOF
ls "$OUT/eval/rationales" | head -3

echo "== 5/6 rationales checked against the real future, drawn on rollout frames"
rm -rf "$OUT/explain"
$PY -m lerobot_awm.explain --policy-path "$OUT/train/checkpoints/last/pretrained_model" \
    --suite "metaworld:$TASK" --episodes 2 --out "$OUT/explain"
$PY - "$OUT/explain/rationales_000.json" <<'PYEOF'
import json, sys
chunks = json.load(open(sys.argv[1]))["chunks"]
for chunk in chunks[:4]:
    print(f"step {chunk['step']:3d}: {chunk['rationale']['sentence']}")
PYEOF
echo "drawn rationales: $OUT/explain/rationale_000.png (first four chunks), rationale_000.gif (every chunk)"

echo "== 6/6 the world model against the real future of held-out expert episodes"
if [ ! -f "$HELDOUT/meta/info.json" ]; then
    $PY -m lerobot_awm.envs.recording --suite "metaworld:$TASK" --episodes-per-task 10 --seed 1000 \
        --root "$HELDOUT" --repo-id "local/awm_heldout_$TASK" --render-size "$SIZE"
fi
$PY -m lerobot_awm.diagnose --policy-path "$OUT/train/checkpoints/last/pretrained_model" \
    --dataset-root "$HELDOUT" --frames 512 --out "$OUT/diagnose.json"
