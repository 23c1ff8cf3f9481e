"""Open-loop action error of trained LeRobot policies on held-out expert episodes.

    python benchmarks/open_loop_error.py --dataset-root outputs/heldout \
        --policy awm_vla=outputs/.../checkpoints/000400/pretrained_model --policy act=... --frames 256

Separates two reasons a policy fails in closed loop: if its predicted chunks are far from the expert's on
frames the expert itself visited, it has not fitted the demonstrations; if they are close, the failure comes
from the loop (drift into states the data never shows, or chunk-to-chunk switching). For every sampled frame
each policy predicts a chunk `--samples` times (different noise for a sampling policy, identical for ACT) and
the script prints, in the dataset's action units, over the executed part of the chunk (`n_action_steps`):
  - l1: mean |predicted - expert| per action dimension and overall;
  - spread: mean standard deviation between the samples of one frame (0 for a deterministic policy), i.e. how
    much two consecutive re-plans from the same state can disagree.
With `--swap-words blue,green` every frame is predicted once more with those two words exchanged in its
instruction (in goal-choice scenes: the other goal's instruction, same scene and same sampling noise), adding
  - l1_swapped: the error against the expert when told the other goal (a policy that reads the instruction
    does worse; one that ignores it scores its l1 again);
  - instruction_effect: mean |chunk(instruction) - chunk(swapped)|, how far the words move the actions (0 for
    a policy without language input, such as ACT);
  - instruction_choice: the share of frames whose chunk is nearer the expert's when told the real instruction
    than when told the swapped one (0.5 for a policy that ignores the words; counted per frame, where the l1s
    average over frames).
With `--first-frames K` only frames whose frame_index is below K are sampled: in goal-choice scenes the start
of an episode is where the words alone decide the goal (later, the gripper's own position gives it away).
Any policy type with a LeRobot checkpoint works (the type is read from its config.json).
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.utils.constants import ACTION

import lerobot_awm  # noqa: F401  (registers awm_vla)
from lerobot_awm.tools.offline import config_settings, load_any_policy


def swap_words(text: str, pair: tuple[str, str]) -> str:
    """`text` with the whole words `pair[0]` and `pair[1]` exchanged, in any case ("Blue" -> "Green")."""
    first, second = (word.lower() for word in pair)

    def other(match: re.Match) -> str:
        word = match.group(1)
        swapped = second if word.lower() == first else first
        return swapped.upper() if word.isupper() else swapped.capitalize() if word[0].isupper() else swapped

    return re.sub(rf"\b({re.escape(first)}|{re.escape(second)})\b", other, text, flags=re.IGNORECASE)


def open_loop_error(
    path: str,
    dataset_root: str,
    frames: int,
    samples: int,
    seed: int,
    overrides: dict,
    swap: tuple[str, str] | None = None,
    first_frames: int | None = None,
) -> dict:
    policy, preprocessor, postprocessor = load_any_policy(path, overrides)
    cfg = policy.config
    repo_id = f"local/{Path(dataset_root).name}"
    meta = LeRobotDatasetMetadata(repo_id, root=dataset_root)
    executed = cfg.n_action_steps
    dataset = LeRobotDataset(
        repo_id, root=dataset_root, delta_timestamps={ACTION: [i / meta.fps for i in range(executed)]}
    )
    candidates = torch.arange(len(dataset))
    if first_frames is not None:
        candidates = candidates[torch.as_tensor(dataset.hf_dataset["frame_index"]) < first_frames]
    order = torch.randperm(len(candidates), generator=torch.Generator().manual_seed(seed))
    chosen = candidates[order[:frames]].tolist()
    loader = torch.utils.data.DataLoader(torch.utils.data.Subset(dataset, chosen), batch_size=32)
    torch.manual_seed(seed)
    errors, spreads, swapped_errors, effects, choices = [], [], [], [], []
    for raw in loader:
        expert = raw[ACTION]  # (B, executed, A) in dataset units
        valid = ~raw[f"{ACTION}_is_pad"]  # (B, executed)
        observation = {k: v for k, v in raw.items() if not k.startswith(ACTION)}
        noise_state = torch.get_rng_state()
        with torch.inference_mode():
            batch = preprocessor(dict(observation))
            chunks = torch.stack(
                [postprocessor(policy.predict_action_chunk(batch))[:, :executed] for _ in range(samples)]
            )  # (S, B, executed, A)
            told_error = (chunks[0] - expert).abs()  # (B, executed, A)
            if swap is not None:
                observation["task"] = [swap_words(task, swap) for task in observation["task"]]
                torch.set_rng_state(noise_state)  # the first sample's noise: only the words differ
                swapped = postprocessor(policy.predict_action_chunk(preprocessor(observation)))[:, :executed]
                swapped_errors.append((swapped - expert).abs()[valid])  # (N, A)
                effects.append((swapped - chunks[0]).abs()[valid])  # (N, A)
                per_frame = valid.unsqueeze(-1).float()  # (B, executed, 1)
                told = (told_error * per_frame).sum(dim=(1, 2))  # (B,)
                misled = ((swapped - expert).abs() * per_frame).sum(dim=(1, 2))  # (B,)
                choices.append(told < misled)  # (B,)
        errors.append(told_error[valid])  # (N, A)
        spreads.append(chunks.std(dim=0)[valid] if samples > 1 else torch.zeros_like(errors[-1]))
    error, spread = torch.cat(errors), torch.cat(spreads)
    swap_scores = {}
    if swap is not None:
        swapped_error, effect, choice = torch.cat(swapped_errors), torch.cat(effects), torch.cat(choices)
        swap_scores = {
            "swapped_words": list(swap),
            "l1_swapped": round(swapped_error.mean().item(), 4),
            "instruction_effect": round(effect.mean().item(), 4),
            "instruction_effect_per_dim": [round(v, 4) for v in effect.mean(0).tolist()],
            "instruction_choice": round(choice.float().mean().item(), 4),
        }
    return {
        "policy": cfg.type,
        "path": path,
        "overrides": overrides,
        "frames": len(chosen),
        "first_frames": first_frames,
        "executed_actions": executed,
        "l1": round(error.mean().item(), 4),
        "l1_per_dim": [round(v, 4) for v in error.mean(0).tolist()],
        "spread": round(spread.mean().item(), 4),
        "spread_per_dim": [round(v, 4) for v in spread.mean(0).tolist()],
        **swap_scores,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--dataset-root", required=True, help="held-out expert episodes (e.g. --seed 1000)")
    parser.add_argument("--policy", action="append", required=True, help="NAME=CHECKPOINT (pretrained_model)")
    parser.add_argument("--frames", type=int, default=256)
    parser.add_argument("--samples", type=int, default=4, help="chunks predicted per frame")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=JSON",
        help="config override for every policy, e.g. num_inference_steps=8",
    )
    parser.add_argument(
        "--swap-words",
        metavar="A,B",
        help="also predict with the words A and B exchanged in every instruction (e.g. blue,green)",
    )
    parser.add_argument(
        "--first-frames", type=int, metavar="K", help="sample only frames whose frame_index is below K"
    )
    parser.add_argument("--output", help="also write the results here as JSON")
    args = parser.parse_args()
    swap = None
    if args.swap_words:
        swap = tuple(word.strip() for word in args.swap_words.split(","))
        if len(swap) != 2 or not all(swap) or swap[0] == swap[1]:
            parser.error(f"--swap-words {args.swap_words!r}: expected two different words, A,B")
    try:
        overrides = config_settings(args.set)
    except ValueError as error:
        parser.error(str(error))
    results = {}
    for spec in args.policy:
        name, _, path = spec.partition("=")
        if not path:
            parser.error(f"--policy {spec!r}: expected NAME=CHECKPOINT")
        results[name] = open_loop_error(
            path, args.dataset_root, args.frames, args.samples, args.seed, overrides, swap, args.first_frames
        )
        r = results[name]
        print(
            f"{name:28s} l1 {r['l1']:.4f} {r['l1_per_dim']}  spread {r['spread']:.4f} {r['spread_per_dim']}"
        )
        if swap is not None:
            print(
                f"{'':28s} l1 with {swap[0]}<->{swap[1]} {r['l1_swapped']:.4f}  instruction effect "
                f"{r['instruction_effect']:.4f} {r['instruction_effect_per_dim']}  "
                f"nearer the expert when told the real instruction: {r['instruction_choice']:.0%}"
            )
    if args.output:
        Path(args.output).write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
