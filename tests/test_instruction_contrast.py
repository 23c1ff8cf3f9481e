"""L_words: supervised contrast over the FiLM pooling's instruction vectors; goals from the paraphrases."""

from __future__ import annotations

import functools
import json
import random
from types import SimpleNamespace

import pytest
import torch
import torch.nn.functional as F  # noqa: N812
from policy_helpers import tiny_config, tiny_policy, training_batch
from torch import Tensor

from lerobot_awm.envs.metaworld.paraphrases import paraphrases
from lerobot_awm.envs.metaworld.tasks import TASKS
from lerobot_awm.policy.components.language import InstructionEmbedder
from lerobot_awm.policy.components.vl_encoder import InstructionFiLM
from lerobot_awm.policy.instruction_augmentation import InstructionAugmenter
from lerobot_awm.policy.objectives import InstructionContrastObjective

BLUE = ["reach the blue goal", "move the hand to the blue marker", "the blue one, please", "touch blue"]
GREEN = [text.replace("blue", "green") for text in BLUE]
POLICY_ONLY = dict(global_alignment=False, object_alignment=False)
REACH_TABLE = ("reach-table-blue", "reach-table-green")


@pytest.fixture
def paraphrase_file(tmp_path):
    """Two phrasings of each colour are the dataset's tasks; each maps to all four of its colour's."""
    table = {text: phrasings for phrasings in (BLUE, GREEN) for text in phrasings[:2]}
    path = tmp_path / "paraphrases.json"
    path.write_text(json.dumps(table))
    return str(path)


def contrast_policy(paraphrase_file, **overrides):
    return tiny_policy(
        instruction_film=True, instruction_paraphrases=paraphrase_file, instruction_contrast_weight=1.0,
        **POLICY_ONLY, **overrides,
    ).train()


def test_tasks_with_the_same_paraphrases_name_one_goal_and_unknown_tasks_their_own():
    augmenter = InstructionAugmenter({BLUE[0]: BLUE, BLUE[1]: BLUE, GREEN[0]: GREEN})
    ids = augmenter.goal_ids([BLUE[0], BLUE[1], GREEN[0], "open the drawer", "open the drawer", "close it"])
    assert ids[0] == ids[1] != ids[2]
    assert ids[3] == ids[4] != ids[5]
    assert len(set(ids[[0, 2, 3, 5]].tolist())) == 4


@pytest.mark.parametrize("missing", [dict(instruction_film=False), dict(instruction_paraphrases=None)])
def test_the_contrast_without_film_or_paraphrases_is_refused_naming_the_field(paraphrase_file, missing):
    settings = dict(instruction_film=True, instruction_paraphrases=paraphrase_file) | missing
    with pytest.raises(ValueError, match="instruction_contrast_weight"):
        tiny_config(instruction_contrast_weight=1.0, **settings)


def test_a_batch_of_one_goal_has_nothing_to_contrast(paraphrase_file):
    policy = contrast_policy(paraphrase_file)
    batch = training_batch(policy.config)
    batch["task"] = [BLUE[0], BLUE[1]] * 2
    loss, info = policy.forward(batch)
    assert info["loss_words"] == 0.0 and "words_cosine_gap" not in info
    assert torch.isfinite(loss)


def test_the_contrast_trains_the_pooling_to_tell_the_goals_apart(paraphrase_file):
    """Only the pooling's keys and query are stepped; FiLM's output layer stays at its zero start, so the
    action loss sends them no gradient and whatever they learn comes from L_words. The pooled vectors of one
    colour's phrasings end up nearer each other than the other colour's: the gap between the two mean
    cosines grows from what the initial (mean) pooling gives."""
    torch.manual_seed(0)
    policy = contrast_policy(paraphrase_file, loss_weighting="fixed")
    batch = training_batch(policy.config, batch_size=8)
    batch["task"] = [BLUE[0], GREEN[0], BLUE[1], GREEN[1]] * 2
    film = policy.model.vl_encoder.instruction_film
    optimizer = torch.optim.AdamW([film.keys.weight, film.query], lr=1e-2)
    gaps = []
    for _ in range(30):
        loss, info = policy.forward(batch)
        gaps.append(info["words_cosine_gap"])
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert sum(gaps[-5:]) / 5 > sum(gaps[:5]) / 5 + 0.1


@functools.cache
def generated_paraphrases() -> tuple[InstructionEmbedder, Tensor, Tensor, Tensor]:
    """200 generated paraphrases per colour of the reach-table pair, embedded once for both poolings:
    the embedder, tokens (400, T, E), mask (400, T) and goal ids (400,)."""
    rng = random.Random(0)
    texts = [text for task in REACH_TABLE for text in rng.sample(paraphrases(task), 200)]
    embedder = InstructionEmbedder(None)
    tokens, mask = embedder(texts, torch.device("cpu"))
    return embedder, tokens, mask, torch.arange(2).repeat_interleave(200)


def held_out_margins(context_layers: int) -> dict[str, float]:
    """L_words alone trains a FiLM pooling (keys, query and context layers) on the generated paraphrases,
    100 steps at batch 32; for each held-out phrasing, the cosine to its own colour's mean pooled paraphrase
    minus that to the other colour's (2 at best, 0 undecided)."""
    torch.manual_seed(0)
    embedder, tokens, mask, goals = generated_paraphrases()
    film = InstructionFiLM(embedder.embed_dim, 8, context_layers=context_layers)
    objective = InstructionContrastObjective(film.pool)
    optimizer = torch.optim.AdamW(
        [p for name, p in film.named_parameters() if not name.startswith("to_scale_shift")], lr=1e-3
    )
    for _ in range(100):
        picked = torch.randint(len(goals), (32,))
        step = SimpleNamespace(language=(tokens[picked], mask[picked]), goal_ids=goals[picked])
        loss = objective(step).loss
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with torch.no_grad():
        pooled = F.normalize(film.pool(tokens, mask), dim=-1)  # (400, E)
        centres = F.normalize(torch.stack([pooled[goals == g].mean(0) for g in (0, 1)]), dim=-1)  # (2, E)
        margins = {}
        for goal, task in enumerate(REACH_TABLE):
            held_out = list(TASKS[task].instructions("heldout"))
            vectors = F.normalize(film.pool(*embedder(held_out, torch.device("cpu"))), dim=-1)
            cosines = vectors @ centres.T  # (n, 2)
            margins |= dict(zip(held_out, (cosines[:, goal] - cosines[:, 1 - goal]).tolist(), strict=True))
    return margins


def test_a_context_layer_lets_a_negated_colour_count_against_its_goal():
    """One query scores each token alone, so "the blue marker, not the green one" pools both colours and
    lands between the goals; a context layer sees the negation and puts it with its goal, as far as the
    sentences that name one colour."""
    single_query, with_context = held_out_margins(0), held_out_margins(1)
    negations = [text for text in single_query if ", not the" in text]
    assert len(negations) == 2
    assert all(single_query[text] < 0.3 for text in negations)
    assert all(margin > 0.6 for margin in with_context.values()), with_context
