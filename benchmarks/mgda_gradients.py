"""Where the three losses' gradients point, and what MGDA makes of them, on a trained awm_vla checkpoint.

    python benchmarks/mgda_gradients.py --policy-path CKPT/pretrained_model --dataset-root TRAIN_DATA \
        [--batches 3] [--batch-size 32] [--out gradients.json]

For training batches of the dataset, the gradients of L_fm, L_align and L_obj are taken with respect to
  - shared_parameters: the encoder and the DiT up to the alignment layer (exact MGDA, loss_weighting="mgda"),
  - vl_tokens: the encoder's output tokens, which every loss reads (MGDA-UB, loss_weighting="mgda_ub"),
  - middle_layer: the DiT's future-token activations after the alignment layer plus the action positions'
    activations there (the representation MGDA-UB used before; the alignment losses reach only the former),
and the script prints, per batch and representation, the pairwise cosines, the gradient norms and the loss
weights that MGDA would use under each normalisation (Sener & Koltun's n * lambda). Near-orthogonal
gradients give lambda = (1/3, 1/3, 1/3) under "l2": a plain sum.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.policies.factory import make_pre_post_processors

from lerobot_awm import AWMVLAPolicy
from lerobot_awm.policy.components.mgda import NORMALIZATIONS
from lerobot_awm.policy.loss_weighting import gradient_cosines, loss_gradients, mgda_weights
from lerobot_awm.utils.files import write_json_atomically


def capture_training_pass(policy: AWMVLAPolicy, batch: dict) -> dict:
    """One training forward with forward hooks on the public modules: the encoder's output tokens, the
    DiT's middle-layer activations and each objective's loss."""
    seen: dict = {"losses": {}}
    model = policy.model
    layer = model.action_head.blocks[policy.config.alignment_layer - 1]

    def keep(name):
        return lambda module, inputs, output: seen.__setitem__(name, output)

    def keep_loss(objective, inputs, output):
        seen["losses"][objective.name] = output.loss

    hooks = [model.vl_encoder.register_forward_hook(keep("vl_tokens")),
             layer.register_forward_hook(keep("middle_layer"))]  # fmt: skip
    for objective in (model.flow_matching, model.global_alignment, model.object_alignment):
        if objective is not None:
            hooks.append(objective.register_forward_hook(keep_loss))
    try:
        policy.forward(batch)
    finally:
        for hook in hooks:
            hook.remove()
    return seen


def gradient_report(policy_path: str, dataset_root: str, batches: int, batch_size: int, seed: int) -> dict:
    torch.manual_seed(seed)
    policy = AWMVLAPolicy.from_pretrained(policy_path)
    policy.config.device = "cpu"
    cfg = policy.config
    preprocessor, _ = make_pre_post_processors(cfg, pretrained_path=policy_path)
    repo_id = f"local/{Path(dataset_root).name}"
    meta = LeRobotDatasetMetadata(repo_id, root=dataset_root)
    dataset = LeRobotDataset(repo_id, root=dataset_root, delta_timestamps=resolve_delta_timestamps(cfg, meta))
    loader = torch.utils.data.DataLoader(
        dataset, batch_size=batch_size, shuffle=True, generator=torch.Generator().manual_seed(seed)
    )
    policy.train()
    rows = []
    for index, raw in zip(range(batches), loader, strict=False):
        seen = capture_training_pass(policy, preprocessor(raw))
        losses = seen["losses"]
        names = list(losses)
        values = [losses[name].detach() for name in names]
        shared = [p for p in policy.model.shared_parameters() if p.requires_grad]
        representations = {"shared_parameters": shared, "vl_tokens": [seen["vl_tokens"]],
                           "middle_layer": [seen["middle_layer"]]}  # fmt: skip
        for label, wrt in representations.items():
            grads = loss_gradients(losses, wrt)
            weights = {
                normalize: mgda_weights(names, grads, values, normalize) for normalize in NORMALIZATIONS
            }
            rows.append({
                "batch": index, "representation": label,
                "losses": {name: float(value) for name, value in zip(names, values, strict=True)},
                "norms": {name: grad.norm().item() for name, grad in zip(names, grads, strict=True)},
                "cosines": gradient_cosines(names, grads), "weights": weights,
            })  # fmt: skip
    return {"policy": policy_path, "dataset": dataset_root, "batch_size": batch_size, "rows": rows}


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--policy-path", required=True, help="awm_vla checkpoint directory (pretrained_model)"
    )
    parser.add_argument("--dataset-root", required=True, help="the dataset it was trained on")
    parser.add_argument("--batches", type=int, default=3)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="also write the report here (JSON)")
    args = parser.parse_args()
    report = gradient_report(args.policy_path, args.dataset_root, args.batches, args.batch_size, args.seed)
    for row in report["rows"]:
        cosines = " ".join(f"{pair} {value:+.3f}" for pair, value in row["cosines"].items())
        norms = " ".join(f"{name} {value:.2e}" for name, value in row["norms"].items())
        print(f"batch {row['batch']} {row['representation']:17s} cos: {cosines} | norms: {norms}")
        for label in ("l2", "none"):
            weights = " ".join(f"{name} {value:.3f}" for name, value in row["weights"][label].items())
            print(f"    weights {label:20s} {weights}")
    if args.out:
        write_json_atomically(args.out, report)


if __name__ == "__main__":
    main()
