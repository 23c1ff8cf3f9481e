#!/usr/bin/env bash
# awm_vla side by side with LeRobot's own policies: the same dataset, training steps, batch, training seeds,
# evaluation scenes (lerobot-eval's seeds 1000+) and held-out phrasings, all through lerobot-train and
# lerobot-eval (examples/common.sh). Run `make demo` first (it records the dataset), then:
#
#     SEEDS="0 1 2" bash benchmarks/compare_policies.sh
#
# Knobs (environment variables): POLICIES (default "awm_vla act"; also "awm_vla_policy_only", the same model
# without any alignment (configs/policy_only.json), and "diffusion", whose default U-Net is slow on a CPU),
# SEEDS (training seeds, default "0"), and those of examples/common.sh. Baselines use the awm_vla action chunk
# (16 predicted, 8 executed) and train from scratch (no hub download of pretrained backbones here).
# Outputs go to $OUT/compare/<policy>/seed<seed>; the last lines are the success table.
set -euo pipefail
cd "$(dirname "$0")/.."
source examples/common.sh
POLICIES="${POLICIES:-awm_vla act}"
SEEDS="${SEEDS:-0}"
[ -f "$DATA/meta/info.json" ] || { echo "no dataset in $DATA: run make demo (or examples/demo.sh) first" >&2; exit 2; }

declare -A POLICY=(  # name: policy type, then its --policy.* flags
    [awm_vla]="awm_vla"
    [awm_vla_policy_only]="awm_vla --policy.global_alignment=false --policy.object_alignment=false"
    [act]="act --policy.chunk_size=16 --policy.n_action_steps=8 --policy.pretrained_backbone_weights=null"
    [diffusion]="diffusion --policy.horizon=16 --policy.n_action_steps=8 --policy.pretrained_backbone_weights=null"
)
for policy in $POLICIES; do
    [ -n "${POLICY[$policy]+x}" ] || { echo "unknown policy $policy (expected one of ${!POLICY[*]})" >&2; exit 2; }
done
for seed in $SEEDS; do  # seed-major, so that an interrupted run still has every policy at the first seeds
    for policy in $POLICIES; do
        dir="$OUT/compare/$policy/seed$seed"
        echo "== $policy, training seed $seed: lerobot-train ($STEPS steps, batch $BATCH), lerobot-eval ($EVAL_EPISODES episodes)"
        read -r type flags <<< "${POLICY[$policy]}"
        # shellcheck disable=SC2086  # flags holds several flags
        train_policy "$type" "$dir/train" "$seed" $flags
        eval_policy "$dir/train/checkpoints/last/pretrained_model" "$dir/eval"
    done
done

echo "== success on evaluation scenes (seeds 1000+, held-out phrasings), $STEPS steps at batch $BATCH on $DATA"
.venv/bin/python - "$OUT/compare" "$SEEDS" $POLICIES <<'PYEOF'
import json, sys
from pathlib import Path
root, seeds = Path(sys.argv[1]), sys.argv[2].split()
for policy in sys.argv[3:]:
    runs = [root / policy / f"seed{seed}" / "eval" / "eval_info.json" for seed in seeds]
    runs = [run for run in runs if run.is_file()]
    if not runs:
        print(f"{policy:10s} no finished run under {root / policy}")
        continue
    overall = [json.loads(run.read_text())["overall"] for run in runs]
    per_seed = ", ".join(f"{run.parent.parent.name} {o['pc_success']:.0f}%" for run, o in zip(runs, overall))
    mean = sum(o["pc_success"] for o in overall) / len(overall)
    print(f"{policy:10s} {mean:5.1f}% mean over {len(runs)} training seeds x {overall[0]['n_episodes']} episodes ({per_seed})")
PYEOF
