"""What the hub model card adds to LeRobot's: how to install this plugin, and the success of the training
run's last evaluation when it ran on one of this package's suites with `--env.outcomes_file` (LeRobot's train
loop logs that success but keeps no record the card could read)."""

from __future__ import annotations

from pathlib import Path

from lerobot_awm.envs.outcomes import read_other_task, summarize

INSTALL_NOTE = """
## Using this AWM-VLA checkpoint

This policy type (`awm_vla`) comes from a LeRobot plugin. Install it next to LeRobot 0.6.1, then load it
with LeRobot's own tools:

```bash
pip install lerobot_policy_awm_vla  # or: pip install git+<this plugin's repository>
lerobot-eval --policy.path=<this repo id> --env.type=<env> ...
```
"""


def training_evaluation_section(cfg) -> str:
    """Markdown on the run's evaluation in simulation; empty when the run did not evaluate (no env, or
    `env_eval_freq` = 0) or its env is not one of this package's suites."""
    env = getattr(cfg, "env", None)
    if env is None or getattr(cfg, "env_eval_freq", 0) <= 0 or not hasattr(env, "outcomes_file"):
        return ""
    scenes = "test" if env.seed_split == "eval" else env.seed_split
    where = (
        f"`{env.type}` task `{env.task}` ({scenes} scenes, {env.instruction_split} phrasings), "
        f"every {cfg.env_eval_freq} steps"
    )
    if env.outcomes_file is None or not Path(env.outcomes_file).is_file():
        return (
            f"\n## Evaluation during training\n\nEvaluated on {where}; its success is in the training log. "
            "Train with `--env.outcomes_file=<file>` for this card to report it.\n"
        )
    per_task = summarize(env.outcomes_file)
    last_step = cfg.steps - cfg.steps % cfg.env_eval_freq
    with_other_task = read_other_task(env.outcomes_file) is not None
    lines = [
        "\n## Evaluation during training\n",
        f"Evaluated on {where}. The last evaluation (step {last_step}), every episode it ran:\n",
        "| Task | Episodes | Success |" + (" Did the other task |" if with_other_task else ""),
        "|---|---|---|" + ("---|" if with_other_task else ""),
    ]
    for task, row in sorted(per_task.items()):
        other = f" {100 * row['did_other_task']:.1f}% |" if with_other_task else ""
        lines.append(f"| {task} | {row['episodes']} | {100 * row['success']:.1f}% |{other}")
    if len(per_task) > 1:
        episodes = sum(row["episodes"] for row in per_task.values())
        successes = sum(row["success"] * row["episodes"] for row in per_task.values())
        overall = f"| all | {episodes} | {100 * successes / episodes:.1f}% |"
        lines.append(overall + (" |" if with_other_task else ""))
    return "\n".join(lines) + "\n"
