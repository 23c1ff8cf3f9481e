#!/usr/bin/env bash
# The main job on a small built-in default: record a Meta-World dataset with the scripted expert,
# train awm_vla on it with lerobot-train, evaluate with lerobot-eval on unseen scenes and held-out
# phrasings (rationales written next to eval_info.json), check and draw the rationales, and measure how much
# of the future the world model predicts on held-out expert episodes.
# Knobs (environment variables, examples/common.sh): TASK, EPISODES, STEPS, BATCH, EVAL_EPISODES, SIZE, OUT,
# POLICY_FLAGS (extra --policy.* flags for lerobot-train, e.g. --policy.vision_backbone=efficientnet_lite0).
set -euo pipefail
cd "$(dirname "$0")/.."
source examples/common.sh
PY=.venv/bin/python
took() { echo "   ($1 took $(( SECONDS - $2 )) s)"; }
HELDOUT="$OUT/heldout_${TASK}_10_${SIZE}px"  # 10 expert episodes from training seeds 1000+ (never trained on)
EXPLAIN="$OUT/eval/explain"  # the drawn rationales, next to lerobot-eval's eval_info.json, videos and rationales

start=$SECONDS
if [ ! -f "$DATA/meta/info.json" ]; then
    echo "== 1/6 recording $EPISODES expert episodes of $TASK into $DATA (progress bar below)"
    $PY -m lerobot_awm.envs.recording --suite "metaworld:$TASK" --episodes-per-task "$EPISODES" \
        --root "$DATA" --repo-id "local/awm_demo_$TASK" --render-size "$SIZE"
    took recording "$start"
else
    echo "== 1/6 reusing the dataset in $DATA"
fi

# About 0.35 s a step at batch 32 and 96 px on 2 cores (benchmarks/bench_data_path.py), plus ~30 s of start-up.
echo "== 2/6 lerobot-train --policy.type=awm_vla ($STEPS steps, batch $BATCH; ~$(( STEPS * 35 / 100 / 60 + 1 )) min on 2 cores)"
start=$SECONDS
train_policy awm_vla "$OUT/train" 0 ${POLICY_FLAGS:-}
TRAIN_S=$(( SECONDS - start ))
took training "$start"
# The budget in steps and in minutes: examples/act_same_minutes.sh gives ACT the same minutes.
printf '{"steps": %d, "batch": %d, "train_s": %d}\n' "$STEPS" "$BATCH" "$TRAIN_S" > "$OUT/train_budget.json"

# About 2.5 s an episode (the experiment runner's evaluations of 50 scenes took 100-125 s on an idle machine).
echo "== 3/6 lerobot-eval on $EVAL_EPISODES unseen scenes with held-out phrasings (~$(( EVAL_EPISODES * 25 / 600 + 1 )) min)"
start=$SECONDS
eval_policy "$OUT/train/checkpoints/last/pretrained_model" "$OUT/eval" --policy.rationale_dir="$OUT/eval/rationales"
took evaluation "$start"

echo "== 4/6 result"
$PY - "$OUT/eval/eval_info.json" <<'PYEOF'
import json, sys
info = json.load(open(sys.argv[1]))
overall = info["overall"]
print(f"success {overall['pc_success']:.1f}% over {overall['n_episodes']} episodes; eval_info: {sys.argv[1]}")
PYEOF
ls "$OUT/eval/rationales" | head -3

echo "== 5/6 rationales checked against the real future in 2 closed-loop episodes, drawn on rollout frames (~2 min)"
start=$SECONDS
rm -rf "$EXPLAIN"
$PY -m lerobot_awm.tools.explain --policy-path "$OUT/train/checkpoints/last/pretrained_model" \
    --suite "metaworld:$TASK" --episodes 2 --out "$EXPLAIN"
$PY - "$EXPLAIN/rationales_000.json" <<'PYEOF'
import json, sys
chunks = json.load(open(sys.argv[1]))["chunks"]
for chunk in chunks[:4]:
    print(f"step {chunk['step']:3d}: {chunk['rationale']['sentence']}")
PYEOF
echo "drawn rationales: $EXPLAIN/rationale_000.png (first four chunks), rationale_000.gif (every chunk)"
took "checking and drawing" "$start"

echo "== 6/6 the world model against the real future of 10 held-out expert episodes (~2 min)"
start=$SECONDS
if [ ! -f "$HELDOUT/meta/info.json" ]; then
    $PY -m lerobot_awm.envs.recording --suite "metaworld:$TASK" --episodes-per-task 10 --seed 1000 \
        --root "$HELDOUT" --repo-id "local/awm_heldout_$TASK" --render-size "$SIZE"
fi
$PY -m lerobot_awm.tools.diagnose --policy-path "$OUT/train/checkpoints/last/pretrained_model" \
    --dataset-root "$HELDOUT" --frames 512 --out "$OUT/diagnose.json"
took diagnosis "$start"

CHECKPOINT="$OUT/train/checkpoints/last/pretrained_model"
echo
echo "== summary (the demo took $SECONDS s)"
$PY - "$OUT/eval/eval_info.json" <<'PYEOF'
import json, sys
overall = json.load(open(sys.argv[1]))["overall"]
print(f"success:     {overall['pc_success']:.1f}% on {overall['n_episodes']} unseen scenes")
PYEOF
echo "checkpoint:  $CHECKPOINT  (lerobot-eval --policy.path=$CHECKPOINT ...)"
echo "rationales:  $EXPLAIN/rationale_000.png, $EXPLAIN/rationale_000.gif, $OUT/eval/rationales/"
echo "diagnosis:   $OUT/diagnose.json"
echo "budget:      $STEPS steps at batch $BATCH, $(( TRAIN_S / 60 )) min $(( TRAIN_S % 60 )) s of training"
echo "compare with LeRobot's ACT trained for the same minutes on the same data and scenes (~$(( TRAIN_S / 60 + 5 )) min):"
echo "  bash examples/act_same_minutes.sh"
