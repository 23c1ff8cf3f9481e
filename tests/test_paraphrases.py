"""Instruction augmentation: the goal-choice paraphrases keep the named colour and stay away from every
held-out phrasing, and the policy draws them in training only."""

import json
import re

import pytest
import torch
from policy_helpers import tiny_policy, training_batch

from lerobot_awm.envs.metaworld.paraphrases import (
    MIN_WORD_DISTANCE,
    main,
    near_any,
    paraphrase_table,
    paraphrases,
    word_distance,
    words,
)
from lerobot_awm.envs.metaworld.tasks import TASKS
from lerobot_awm.policy.instruction_augmentation import PARAPHRASE_PROBABILITY, InstructionAugmenter

GOAL_CHOICE = [name for name, task in TASKS.items() if task.goal_choice]


def test_no_paraphrase_is_a_heldout_phrasing_or_close_to_one():
    heldout_texts = {h for name in GOAL_CHOICE for h in TASKS[name].heldout_instructions}
    heldout = [words(h) for h in heldout_texts]
    generated = {s for name in GOAL_CHOICE for s in paraphrases(name)}
    assert len(generated) > 1000 and not generated & heldout_texts
    closest = min((word_distance(words(s), h), s, h) for s in generated for h in heldout)
    assert closest[0] >= MIN_WORD_DISTANCE, closest
    assert word_distance(words("reach the blue goal"), words("reach the green goal")) == 1  # counts words
    assert word_distance(words("take the puck"), words("take puck and lift")) == 3


def test_the_filter_that_drops_sentences_near_a_heldout_phrasing_agrees_with_the_full_distance():
    """The generator drops any sentence within MIN_WORD_DISTANCE words of a held-out phrasing, through a
    cheap bound before the distance: "grab the puck and set it at the blue dot" would be 2 words from
    "take the puck and set it at the blue dot"."""
    heldout = [words(h) for name in GOAL_CHOICE for h in TASKS[name].heldout_instructions]
    for sentence in ["grab the puck and set it at the blue dot", "take the puck and set it at the green goal",
                     "nudge the disc to the blue goal", *(" ".join(h) for h in heldout[:3])]:
        brute_force = min(word_distance(words(sentence), h) for h in heldout) < MIN_WORD_DISTANCE
        assert near_any(words(sentence), heldout) == brute_force, sentence
    assert near_any(words("take the puck and set it at the green goal"), heldout)


def test_every_paraphrase_names_its_colour_and_the_other_only_to_exclude_it():
    for name in GOAL_CHOICE:
        colour = TASKS[name].goal_choice
        other = "green" if colour == "blue" else "blue"
        for sentence in paraphrases(name):
            assert colour in words(sentence), sentence
            if other in words(sentence):
                before = sentence[: sentence.index(other)]
                assert re.search(r"\b(not|never|rather than|ignore)\b", before), sentence


def test_the_table_maps_each_training_phrasing_to_paraphrases_of_its_colour(tmp_path):
    table = paraphrase_table(["reach-blue", "reach-table-blue", "push-green"])
    expected = {*TASKS["reach-blue"].train_instructions, *TASKS["reach-table-blue"].train_instructions,
                *TASKS["push-green"].train_instructions}
    assert set(table) == expected
    assert all("blue" in words(s) for s in table["reach the blue goal"])
    assert all("puck" in words(s) for s in table["push the puck to the green goal"])
    with pytest.raises(ValueError, match="'reach' is not a goal-choice task"):
        paraphrase_table(["reach"])
    out = tmp_path / "paraphrases.json"
    main(["--tasks", "goal-choice6", "--out", str(out)])
    assert set(json.loads(out.read_text())) >= set(TASKS["pick-place-green"].train_instructions)


def test_the_augmenter_replaces_about_half_and_leaves_unknown_instructions():
    options = ["go to the blue spot", "head for the blue mark"]
    augmenter = InstructionAugmenter({"reach the blue goal": options})
    torch.manual_seed(0)
    drawn = augmenter(["reach the blue goal"] * 400 + ["open the drawer"])
    assert drawn[-1] == "open the drawer"
    replaced = sum(s != "reach the blue goal" for s in drawn[:-1]) / 400
    assert abs(replaced - PARAPHRASE_PROBABILITY) < 0.1
    assert set(drawn[:-1]) == {"reach the blue goal", *options}


def test_a_bad_paraphrase_file_names_the_field(tmp_path):
    with pytest.raises(FileNotFoundError, match="instruction_paraphrases"):
        InstructionAugmenter.from_file(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"reach the blue goal": "go to the blue spot"}))
    with pytest.raises(ValueError, match=r"instruction_paraphrases.*\{task string: \[non-empty strings\]\}"):
        InstructionAugmenter.from_file(bad)


def test_the_policy_reads_paraphrases_in_training_only(tmp_path, monkeypatch):
    path = tmp_path / "paraphrases.json"
    table = {"push the block 0": ["shove block zero"], "push the block 1": ["shove block one"]}
    path.write_text(json.dumps(table))
    policy = tiny_policy(instruction_paraphrases=str(path))
    seen: list[list[str]] = []
    embed = policy.model.instructions.__call__

    def recording(instructions, device):
        seen.append(list(instructions))
        return embed(instructions, device)

    monkeypatch.setattr(type(policy.model.instructions), "__call__", lambda self, i, d: recording(i, d))
    batch = training_batch(policy.config, batch_size=16)
    torch.manual_seed(0)
    policy.train().forward(batch)
    assert {"shove block zero", "shove block one"} & set(seen[0]) and set(seen[0]) & set(batch["task"])
    seen.clear()
    policy.eval().forward(batch)  # evaluation never augments
    assert set(seen[0]) <= set(batch["task"])
