"""How much of the frozen sentence encoder's pooled instruction embedding the goal's colour moves, against how
much the phrasing does: the cosine between the pooled embeddings (the mean over word pieces that
`pool_instruction` feeds the policy) of two goal-choice tasks' phrasings.

    HF_HUB_OFFLINE=1 python benchmarks/instruction_similarity.py [--tasks reach-table-blue,reach-table-green]
        [--split train] [--policy CHECKPOINT]

Prints three mean cosines: the same phrasing naming the other colour (phrasing i of one task against phrasing
i of the other: the pairs are written as the same sentence with the colours exchanged), two phrasings of one
task, and two different phrasings of the two tasks. When the first is near 1 and far above the second, a
policy sees the phrasing in this embedding far more than the goal.

    HF_HUB_OFFLINE=1 python benchmarks/instruction_similarity.py --nearest goal-choice6 [--policy CHECKPOINT]

With `--nearest` (a task set or comma-separated goal-choice tasks), prints instead, for each held-out
phrasing, the task whose training phrasings and paraphrases (their mean pooled embedding) it lies nearest to,
by the mean pooling and, with `--policy`, by the learned one: which task a sentence reads as.

With `--policy` (a checkpoint trained with `instruction_film=true`), also prints the weight its learned
pooling gives each word piece of the first task's phrasings, and the same three cosines for that pooling
instead of the mean: whether training taught the pooling to read the colour; and each phrasing's margin
(as `python -m lerobot_awm.tools.instruction_pooling` scores it) against the paraphrase table's two colours.
"""

from __future__ import annotations

import argparse
import re

import torch

from lerobot_awm import AWMVLAPolicy
from lerobot_awm.envs.metaworld.paraphrases import goal_choice_tasks, paraphrase_table
from lerobot_awm.envs.metaworld.tasks import TASKS
from lerobot_awm.policy.components.language import InstructionEmbedder, pool_instruction
from lerobot_awm.policy.components.vl_encoder import InstructionFiLM
from lerobot_awm.tools.instruction_pooling import margins


def pooled(
    embedder: InstructionEmbedder, texts: list[str], film: InstructionFiLM | None = None
) -> torch.Tensor:
    tokens, mask = embedder(texts, torch.device("cpu"))  # (N, T, E), (N, T)
    with torch.no_grad():
        vectors = pool_instruction(tokens, mask) if film is None else film.pool(tokens, mask)  # (N, E)
    return torch.nn.functional.normalize(vectors, dim=-1)


def print_cosines(first: torch.Tensor, second: torch.Tensor) -> None:
    """first, second: (n, E) unit vectors of the two tasks' phrasings, phrasing i against phrasing i."""
    across = first @ second.T  # (n, n)
    within = first @ first.T  # (n, n)
    off_diagonal = ~torch.eye(first.shape[0], dtype=torch.bool)
    print(f"  same phrasing, other colour:       {across.diagonal().mean():.3f}")
    print(f"  other phrasing, same colour:       {within[off_diagonal].mean():.3f}")
    print(f"  other phrasing, other colour:      {across[off_diagonal].mean():.3f}")


def print_pooling_weights(embedder: InstructionEmbedder, film: InstructionFiLM, texts: list[str]) -> None:
    tokens, mask = embedder(texts, torch.device("cpu"))  # (N, T, E), (N, T)
    with torch.no_grad():
        weights = film.weights(tokens, mask)  # (N, T)
    for i, text in enumerate(texts):
        tokenizer = embedder.tokenizer
        pieces = [tokenizer.cls_token, *tokenizer.tokenize(text), tokenizer.sep_token]
        print("  " + " ".join(f"{piece}:{weights[i, j]:.2f}" for j, piece in enumerate(pieces)))


def print_nearest(embedder: InstructionEmbedder, film: InstructionFiLM | None, names: list[str]) -> None:
    table = paraphrase_table(names)
    taught = [[*TASKS[name].train_instructions, *table[TASKS[name].train_instructions[0]]] for name in names]
    centres = torch.stack([pooled(embedder, sentences, film).mean(0) for sentences in taught])  # (n_tasks, E)
    centres = torch.nn.functional.normalize(centres, dim=-1)
    print(f"  {'task':18s} {'nearest':18s} cosine  own   held-out phrasing")
    for name in names:
        for sentence in TASKS[name].heldout_instructions:
            cosines = centres @ pooled(embedder, [sentence], film)[0]  # (n_tasks,)
            nearest = names[int(cosines.argmax())]
            own = cosines[names.index(name)]
            print(f"  {name:18s} {nearest:18s} {cosines.max():6.2f} {own:5.2f}  {sentence}")


def learned_pooling(path: str) -> tuple[InstructionEmbedder, InstructionFiLM]:
    """The sentence encoder and FiLM pooling of an `instruction_film` checkpoint."""
    policy = AWMVLAPolicy.from_pretrained(path).eval()
    film = policy.model.vl_encoder.instruction_film
    if film is None:
        raise SystemExit(f"--policy: {path} was trained without instruction_film")
    return policy.model.instructions, film


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--tasks", default="reach-table-blue,reach-table-green", help="two goal-choice tasks")
    parser.add_argument("--split", default="train", choices=("train", "heldout"), help="which phrasings")
    parser.add_argument("--policy", help="an instruction_film checkpoint: also its learned pooling")
    parser.add_argument("--nearest", help="a task set or goal-choice tasks: held-out phrasings' nearest task")
    args = parser.parse_args()
    if args.nearest:
        try:
            names = goal_choice_tasks(args.nearest)
        except ValueError as error:
            raise SystemExit(f"--nearest: {error}") from None
        print("nearest task of each held-out phrasing, by the mean pooling:")
        print_nearest(InstructionEmbedder(None), None, names)
        if args.policy:
            print(f"by {args.policy}'s learned pooling:")
            print_nearest(*learned_pooling(args.policy), names)
        return
    names = args.tasks.split(",")
    if len(names) != 2 or any(name not in TASKS for name in names):
        raise SystemExit(f"--tasks: expected two task names of the Meta-World suite, got {args.tasks!r}")
    phrasings = [TASKS[name].instructions(args.split) for name in names]
    if len(phrasings[0]) != len(phrasings[1]):
        raise SystemExit(f"--tasks: {names} have different numbers of {args.split} phrasings")
    colours = [TASKS[name].goal_choice for name in names]
    if None in colours or colours[0] == colours[1]:
        raise SystemExit(f"--tasks: expected two goal-choice tasks of different colours, got {names}")
    exchange = dict(zip(colours, reversed(colours), strict=True))
    for a, b in zip(*phrasings, strict=True):
        if re.sub("|".join(colours), lambda word: exchange[word.group()], a) != b:
            raise SystemExit(f"--tasks: {b!r} is not {a!r} with the colours exchanged")
    n = len(phrasings[0])
    embedder = InstructionEmbedder(None)
    print(f"{args.split} phrasings of {names[0]} and {names[1]} ({n} each), cosine of pooled embeddings:")
    print_cosines(pooled(embedder, list(phrasings[0])), pooled(embedder, list(phrasings[1])))
    if args.policy:
        embedder, film = learned_pooling(args.policy)
        print(f"{args.policy}'s learned pooling, weight of each word piece ({names[0]}):")
        print_pooling_weights(embedder, film, list(phrasings[0]))
        print("cosine of the embeddings it pools:")
        print_cosines(pooled(embedder, list(phrasings[0]), film), pooled(embedder, list(phrasings[1]), film))
        table = paraphrase_table(names)
        goal_sentences = [table[TASKS[name].train_instructions[0]] for name in names]
        print("margin of each phrasing: cosine to its colour's mean pooled paraphrase minus the other's "
              "(2 at best, 0 undecided):")
        per_phrasing = margins(embedder, film, goal_sentences, [list(p) for p in phrasings])
        for sentences, per_goal in zip(phrasings, per_phrasing, strict=True):
            for sentence, margin in zip(sentences, per_goal, strict=True):
                print(f"  {margin:5.2f}  {sentence}")


if __name__ == "__main__":
    main()
