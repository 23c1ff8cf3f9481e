"""L_words: supervised contrast over the FiLM pooling's instruction vectors; goals from the paraphrases."""

from __future__ import annotations

import json
import random

import pytest
import torch
from policy_helpers import tiny_config, tiny_policy, training_batch

from lerobot_awm.envs.metaworld.paraphrases import paraphrase_table
from lerobot_awm.envs.metaworld.tasks import TASKS
from lerobot_awm.policy.components.language import InstructionEmbedder
from lerobot_awm.policy.instruction_augmentation import InstructionAugmenter
from lerobot_awm.tools.instruction_pooling import fit_pooling, margins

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


def test_film_and_the_contrast_read_one_pooling_per_training_pass(paraphrase_file):
    """One pass of the context layers costs about a third of the DiT's forward; FiLM and L_words share it."""
    policy = contrast_policy(paraphrase_file, instruction_film_layers=1)
    passes = []
    policy.model.vl_encoder.instruction_film.context[0].register_forward_hook(lambda *_: passes.append(1))
    batch = training_batch(policy.config)
    batch["task"] = [BLUE[0], GREEN[0], BLUE[1], GREEN[1]]
    _, info = policy.forward(batch)
    assert len(passes) == 1
    assert info["loss_words"] > 0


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


def held_out_margins(context_layers: int) -> dict[str, float]:
    """L_words alone fits a FiLM pooling to 150 generated paraphrases per colour of the reach-table pair in
    150 steps; each held-out phrasing's margin (`tools.instruction_pooling`: 2 at best, 0 undecided)."""
    full = paraphrase_table(list(REACH_TABLE))
    table = {phrasing: random.Random(0).sample(options, 150) for phrasing, options in full.items()}
    phrasings = [list(TASKS[task].train_instructions) for task in REACH_TABLE]
    embedder = InstructionEmbedder(None)
    film = fit_pooling(
        embedder, InstructionAugmenter(table), [p for per_task in phrasings for p in per_task],
        context_layers=context_layers, steps=150, seed=0, learning_rate=1e-3,
    )
    held_out = [list(TASKS[task].instructions("heldout")) for task in REACH_TABLE]
    per_goal = margins(embedder, film, [table[per_task[0]] for per_task in phrasings], held_out)
    return {
        sentence: margin
        for sentences, per_sentence in zip(held_out, per_goal, strict=True)
        for sentence, margin in zip(sentences, per_sentence, strict=True)
    }


def test_a_context_layer_lets_a_negated_colour_count_against_its_goal():
    """One query scores each token alone, so "the blue marker, not the green one" pools both colours and
    lands between the goals; a context layer sees the negation and puts it with its goal, as far as the
    sentences that name one colour."""
    single_query, with_context = held_out_margins(0), held_out_margins(1)
    negations = [text for text in single_query if ", not the" in text]
    assert len(negations) == 2
    assert all(single_query[text] < 0.3 for text in negations)
    assert all(margin > 0.6 for margin in with_context.values()), with_context
