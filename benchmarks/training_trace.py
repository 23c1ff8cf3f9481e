"""Did the code change what a row trains between two commits? A 20-step loss trace, bit for bit, in seconds.

A results table is made at one commit and read at later ones. Rerunning a cell to check it still holds costs
10-60 minutes and its outcome is noisy; this checks the cause directly. Each commit's tree is checked out in a
temporary git worktree; a tiny policy (`tests/policy_helpers.py` of that commit, with the given config
options) trains a few steps on one synthetic batch under fixed seeds, and each step's loss is printed as the
exact bits of the float. Identical traces: the commits compute the same training for those options. The
first step that differs says when: at step 0 (the initialisation or the forward changed), or later (the
backward or the update; one ulp at step 3 is a change of float rounding order, which over a full run acts as
a fresh training draw). Usage:

    .venv/bin/python benchmarks/training_trace.py d4edeb3 HEAD \
        --option instruction_film=true --option instruction_film_layers=1 \
        --option instruction_contrast_weight=1.0 --option instruction_paraphrases=tiny

`instruction_paraphrases=tiny` writes a two-task paraphrase table for the synthetic batch's instructions.
Option values are JSON (true, 1.0, "cnn") or plain strings. One CPU thread, so the trace does not depend on
the machine's core count.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# The synthetic batch's instructions (`policy_helpers.training_batch`) and two paraphrases of each.
TINY_PARAPHRASES = {
    "push the block 0": ["move the block zero", "shove block 0 over"],
    "push the block 1": ["move the block one", "shove block 1 over"],
}
TRACE = """
import json, sys, torch
torch.set_num_threads(1)
from policy_helpers import tiny_policy, training_batch
options, steps = json.loads(sys.argv[1]), int(sys.argv[2])
policy = tiny_policy(0, **options).train()
batch = training_batch(policy.config, batch_size=8)
optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-3)
for step in range(steps):
    torch.manual_seed(100 + step)
    loss, _ = policy.forward({k: v.clone() if torch.is_tensor(v) else list(v) for k, v in batch.items()})
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    print(loss.item().hex())
"""


def parse_option(text: str) -> tuple[str, object]:
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise SystemExit(
            f"training_trace: --option {text!r}: expected NAME=VALUE, e.g. instruction_film=true"
        )
    try:
        return name, json.loads(value)
    except json.JSONDecodeError:
        return name, value


def trace(commit: str, options: dict, steps: int, scratch: Path) -> list[str]:
    """The loss bits of `steps` training steps of the tiny policy at `commit`."""
    tree = scratch / commit.replace("/", "_")
    git = ["git", "-C", str(REPO), "worktree"]
    subprocess.run([*git, "add", "--detach", "-q", str(tree), commit], check=True)
    try:
        result = subprocess.run(
            [sys.executable, "-c", TRACE, json.dumps(options), str(steps)],
            cwd=tree,
            env={**os.environ, "PYTHONPATH": f"{tree}:{tree / 'tests'}", "HF_HUB_OFFLINE": "1"},
            capture_output=True,
            text=True,
        )
    finally:
        subprocess.run([*git, "remove", "--force", str(tree)], check=True)
    if result.returncode != 0:
        raise SystemExit(
            f"training_trace: the tiny policy did not train at {commit}:\n{result.stderr[-2000:]}"
        )
    return result.stdout.split()


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("commits", nargs="+", help="two or more commits; each is compared with the first")
    parser.add_argument("--option", action="append", default=[], help="a config option NAME=VALUE")
    parser.add_argument("--steps", type=int, default=20)
    args = parser.parse_args()
    if len(args.commits) < 2:
        raise SystemExit("training_trace: name at least two commits")
    options = dict(parse_option(text) for text in args.option)
    with tempfile.TemporaryDirectory() as scratch:
        if options.get("instruction_paraphrases") == "tiny":
            table = Path(scratch) / "paraphrases.json"
            table.write_text(json.dumps(TINY_PARAPHRASES))
            options["instruction_paraphrases"] = str(table)
        traces = {commit: trace(commit, options, args.steps, Path(scratch)) for commit in args.commits}
    first, *others = args.commits
    print(f"options: {options or 'the defaults'} (tiny policy, {args.steps} steps, one thread)")
    for commit in others:
        pairs = zip(traces[first], traces[commit], strict=True)
        differing = [step for step, (a, b) in enumerate(pairs) if a != b]
        if not differing:
            print(f"{commit}: the same loss bits as {first} at every step")
        else:
            step = differing[0]
            print(
                f"{commit}: departs from {first} at step {step} ({traces[first][step]} against "
                f"{traces[commit][step]}); {len(differing)} of {args.steps} steps differ"
            )


if __name__ == "__main__":
    main()
