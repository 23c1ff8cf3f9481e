#!/usr/bin/env bash
# LeRobot's own policies side by side with awm_vla: the same dataset, training steps, batch, seed, evaluation
# seeds and held-out phrasings, through lerobot-train and lerobot-eval. Run `make demo` first (it records the
# dataset and trains awm_vla), then:
#
#     bash benchmarks/compare_policies.sh            # POLICIES="act diffusion" by default
#
# Knobs (environment variables, defaults as in examples/demo.sh): TASK, EPISODES, STEPS, BATCH, EVAL_EPISODES,
# SIZE, OUT, POLICIES. Baselines use the awm_vla chunk (16 predicted, 8 executed) and train from scratch
# (no hub download of pretrained backbones here). Prints one line of success per policy.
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
POLICIES="${POLICIES:-act diffusion}"
DATA="$OUT/data_${TASK}_${EPISODES}_${SIZE}px"
[ -f "$DATA/meta/info.json" ] || { echo "no dataset in $DATA: run make demo (or examples/demo.sh) first" >&2; exit 2; }

declare -A FLAGS=(
    [act]="--policy.chunk_size=16 --policy.n_action_steps=8 --policy.pretrained_backbone_weights=null"
    [diffusion]="--policy.horizon=16 --policy.n_action_steps=8 --policy.pretrained_backbone_weights=null"
)
for policy in $POLICIES; do
    [ -n "${FLAGS[$policy]+x}" ] || { echo "unknown policy $policy (expected one of ${!FLAGS[*]})" >&2; exit 2; }
    echo "== $policy: lerobot-train ($STEPS steps, batch $BATCH) then lerobot-eval ($EVAL_EPISODES episodes)"
    rm -rf "$OUT/compare/$policy"
    # shellcheck disable=SC2086  # FLAGS holds several flags
    .venv/bin/lerobot-train --policy.type="$policy" ${FLAGS[$policy]} --policy.device=cpu --policy.push_to_hub=false \
        --dataset.repo_id="local/awm_demo_$TASK" --dataset.root="$DATA" --output_dir="$OUT/compare/$policy/train" \
        --steps="$STEPS" --batch_size="$BATCH" --num_workers=2 --save_freq="$STEPS" --log_freq=50 \
        --wandb.enable=false --seed=0
    .venv/bin/lerobot-eval --policy.path="$OUT/compare/$policy/train/checkpoints/last/pretrained_model" \
        --policy.device=cpu --env.type=awm_metaworld --env.task="$TASK" --env.instruction_split=heldout \
        --env.render_size="$SIZE" --eval.n_episodes="$EVAL_EPISODES" --eval.batch_size=1 --eval.use_async_envs=false \
        --output_dir="$OUT/compare/$policy/eval"
done

report() {  # name, eval_info.json
    [ -f "$2" ] || { echo "$1: no $2"; return; }
    .venv/bin/python - "$1" "$2" <<'PYEOF'
import json, sys
overall = json.load(open(sys.argv[2]))["overall"]
print(f"{sys.argv[1]:10s} {overall['pc_success']:5.1f}% of {overall['n_episodes']} episodes  ({sys.argv[2]})")
PYEOF
}
echo "== success on $EVAL_EPISODES evaluation episodes (seeds 1000+, held-out phrasings), $STEPS steps, batch $BATCH"
report awm_vla "$OUT/eval/eval_info.json"
for policy in $POLICIES; do report "$policy" "$OUT/compare/$policy/eval/eval_info.json"; done
