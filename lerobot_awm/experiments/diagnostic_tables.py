"""The tables beside success: the loss weights each row's training logged and diagnose's world-model scores,
each score against the baseline it must beat."""

from __future__ import annotations

import numpy as np


def loss_weighting_table(results: dict, dataset_key: str, budget: int) -> list[str]:
    """The loss weights and gradient cosines each row's training logged (mean over logged steps, then over
    seeds): whether MGDA moved the weights away from a plain sum, and why."""
    by_row: dict[str, list[dict]] = {}
    for cell in results["cells"].values():
        if (cell["dataset"], cell["budget"]) == (dataset_key, budget) and cell.get("loss_weighting"):
            by_row.setdefault(cell["row"], []).append(cell["loss_weighting"])
    if not by_row:
        return []
    names = sorted({name for logs in by_row.values() for log in logs for name in log},
                   key=lambda name: (not name.startswith("weight_"), name))  # fmt: skip
    lines = [
        "",
        "Loss weighting through training (lerobot-train's logged `weight_*` and, under MGDA, `grad_cos_*`: "
        "the cosine between two losses' gradients on MGDA's inputs; mean over logged steps and seeds):",
        "",
        "| row | seeds | " + " | ".join(f"`{name}`" for name in names) + " |",
        "|---|---|" + "---|" * len(names),
    ]
    for row, logs in by_row.items():
        cells = [
            f"{np.mean(values):.3f}" if (values := [log[n] for log in logs if n in log]) else "—"
            for n in names
        ]
        lines.append(f"| {row} | {len(logs)} | " + " | ".join(cells) + " |")
    return lines


def world_model_table(results: dict, dataset_key: str, budget: int) -> list[str]:
    """Diagnose's scores of the rows that have them (mean over seeds), each against the baseline it must
    beat: a world model that predicts the future has positive gaps and a position ratio below 1."""
    by_row: dict[str, list[dict]] = {}
    for cell in results["cells"].values():
        if (cell["dataset"], cell["budget"]) == (dataset_key, budget) and "world_model" in cell:
            by_row.setdefault(cell["row"], []).append(cell["world_model"])
    if not by_row:
        return []

    def mean(scores: list[dict], value) -> str:
        values = [v for v in (value(s) for s in scores) if v is not None]
        return f"{np.mean(values):+.3f}" if values else "—"

    def gap(a: str, b: str):
        return lambda s: None if s.get(a) is None or s.get(b) is None else s[a] - s[b]

    def ratio(a: str, b: str):
        return lambda s: None if s.get(a) is None or not s.get(b) else s[a] / s[b]

    def readout_cells(scores: list[dict]) -> str:  # position / slot mean | moves - majority | direction
        return " | ".join(
            mean(scores, value)
            for value in (
                ratio("position_error_future_m", "position_error_future_slot_mean_m"),
                gap("moving_object_accuracy", "moving_object_majority_baseline"),
                lambda s: s.get("direction_cosine"),
            )
        )

    def complement(a: str):
        return lambda s: None if s.get(a) is None else 1.0 - s[a]

    episodes = results["experiment"].get("diagnose_episodes")
    lines = [
        "",
        f"World model (`lerobot_awm.tools.diagnose`, {episodes} held-out expert episodes per task, mean over "
        "seeds): cosine of the future tokens with the future frame's target minus that with the current "
        "frame's; the ceiling of that gap (1 − cosine of the two frames' targets: what a perfect predictor "
        "would score); minus another sample's; object cosine minus shuffled; future position error / "
        "slot-mean error (< 1 beats the baseline); 'moves or not' accuracy minus the majority; direction "
        "cosine (these three as the object readout reads them); future positions read linearly from Psi's "
        "predictions, error / slot-mean error (what a readout could read); object positions now read "
        "linearly from the EMA target's tokens, error / slot-mean error (does the target know the scene?); "
        "swap faithfulness: cosine between the changes of the predicted gripper motion and of the gripper "
        "actions when a frame's future tokens are replaced by another frame's (do the actions follow the "
        "world model?).",
        "",
        "| row | seeds | future − current | ceiling | future − shuffled | objects − shuffled "
        "| position / slot mean | moves − majority | direction | Psi probe / slot mean "
        "| target probe / slot mean | swap faithfulness |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row, scores in by_row.items():
        if all(s.get("align_cosine") is None and s.get("obj_cosine") is None for s in scores):
            continue  # policy-only: the token probe's table below has its only scores
        lines.append(
            f"| {row} | {len(scores)} "
            f"| {mean(scores, gap('align_cosine', 'align_cosine_current_frame'))} "
            f"| {mean(scores, complement('align_target_current_vs_future'))} "
            f"| {mean(scores, gap('align_cosine', 'align_cosine_shuffled'))} "
            f"| {mean(scores, gap('obj_cosine', 'obj_cosine_shuffled'))} "
            f"| {readout_cells(scores)} "
            f"| {mean(scores, lambda s: s.get('predicted_object_probe_error_ratio'))} "
            f"| {mean(scores, lambda s: s.get('target_probe_error_ratio'))} "
            f"| {mean(scores, lambda s: s.get('faithfulness_swap_cosine'))} |"
        )
    probed = {
        row: [s["token_probe"] for s in scores if s.get("token_probe")] for row, scores in by_row.items()
    }
    if any(probed.values()):
        lines += [
            "",
            "The future tokens themselves read linearly (diagnose's `token_probe`: ridge regression from the "
            "future-token activations to the objects' positions now and H steps ahead, fit on other held-out "
            "episodes), scored as the readout is above: the same instrument for every row, policy-only "
            "included, whose future tokens only the action loss trains (the floor alignment must beat).",
            "",
            "| row | seeds | position / slot mean | moves − majority | direction |",
            "|---|---|---|---|---|",
        ]
        for row, scores in probed.items():
            if scores:
                lines.append(f"| {row} | {len(scores)} | {readout_cells(scores)} |")
    return lines
