#!/usr/bin/env bash
# LeRobot's ACT beside the demo at the same wall-clock: trained on the demo's dataset for as many minutes as
# the demo's lerobot-train took, then evaluated on the same unseen scenes. ACT's step costs several times
# awm_vla's on a CPU, so the same steps would be a different budget; the same minutes is the user's budget.
# Run `make demo` first (it writes $OUT/train_budget.json). Knobs as the demo's (examples/common.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
source examples/common.sh
PY=.venv/bin/python
BUDGET="$OUT/train_budget.json"
if [ ! -f "$BUDGET" ] || [ ! -f "$DATA/meta/info.json" ]; then
    echo "act_same_minutes: $BUDGET or the dataset $DATA is missing; run make demo (with the same OUT) first" >&2
    exit 2
fi
# awm_vla's action chunk (16 predicted, 8 executed); a ResNet-18 trained from scratch (no hub download).
ACT_FLAGS=(--policy.chunk_size=16 --policy.n_action_steps=8 --policy.pretrained_backbone_weights=null)
AWM_TRAIN_S=$($PY -c "import json, sys; print(json.load(open(sys.argv[1]))['train_s'])" "$BUDGET")

# A short run measures ACT's start-up and step time on this machine, so its steps fill the same minutes.
PROBE_STEPS=30
echo "== 1/3 measuring ACT's step time ($PROBE_STEPS steps)"
start=$SECONDS
STEPS=$PROBE_STEPS LOG_FREQ=10 train_policy act "$OUT/act_probe" 0 "${ACT_FLAGS[@]}" 2>&1 \
    | tee "$OUT/act_probe.log" | grep -E "step:$PROBE_STEPS " || true
PROBE_S=$(( SECONDS - start ))
ACT_STEPS=$($PY - "$OUT/act_probe.log" "$PROBE_S" "$PROBE_STEPS" "$AWM_TRAIN_S" <<'PYEOF'
import sys
from pathlib import Path

from lerobot_awm.tools.training_plot import parse_training_log

log, probe_s, probe_steps, awm_s = Path(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
series = parse_training_log(log.read_text())
if "updt_s" not in series:
    sys.exit(f"act_same_minutes: no step timing in {log}; did the ACT probe fail? (its log is there)")
step_s = series["updt_s"][-1][1] + series["data_s"][-1][1]  # the last window: past the warm-up
start_up_s = max(probe_s - probe_steps * step_s, 0.0)
print(max(int((awm_s - start_up_s) / step_s), 1))
PYEOF
)
rm -rf "$OUT/act_probe"
echo "   ACT gets $ACT_STEPS steps to fill awm_vla's ${AWM_TRAIN_S%.*} s of training"

echo "== 2/3 lerobot-train --policy.type=act ($ACT_STEPS steps, batch $BATCH)"
start=$SECONDS
STEPS=$ACT_STEPS train_policy act "$OUT/act_train" 0 "${ACT_FLAGS[@]}"
ACT_TRAIN_S=$(( SECONDS - start ))

echo "== 3/3 lerobot-eval on $EVAL_EPISODES unseen scenes with held-out phrasings"
eval_policy "$OUT/act_train/checkpoints/last/pretrained_model" "$OUT/act_eval"

echo
echo "== ACT against awm_vla at the same training minutes"
$PY - "$BUDGET" "$OUT/eval/eval_info.json" "$OUT/act_eval/eval_info.json" "$ACT_STEPS" "$ACT_TRAIN_S" <<'PYEOF'
import json, sys

budget = json.load(open(sys.argv[1]))
awm, act = (json.load(open(path))["overall"] for path in sys.argv[2:4])
act_steps, act_s = int(sys.argv[4]), float(sys.argv[5])
print(f"awm_vla: {awm['pc_success']:.1f}% after {budget['steps']} steps in {budget['train_s'] / 60:.1f} min")
print(f"ACT:     {act['pc_success']:.1f}% after {act_steps} steps in {act_s / 60:.1f} min")
print(f"(both on the same {act['n_episodes']} unseen scenes, batch {budget['batch']}, one training seed)")
PYEOF
