"""Design options of the policy: spatial-softmax keypoint tokens, the CNN's residual blocks, observation- and
instruction-conditioned DiT norms, the instruction-conditioned CNN and its attention pooling, the inference
noise scale, coherent chunk selection; what each does, and that each adds only its own weights (old
checkpoints: see test_checkpoint_errors)."""

import pytest
import torch
from policy_helpers import inference_batch, tiny_config, tiny_policy, training_batch

from lerobot_awm.policy.components.chunk_selection import most_coherent
from lerobot_awm.policy.components.language import AttentionPooling, pool_instruction
from lerobot_awm.policy.components.vision import SpatialKeypoints


def test_a_keypoint_sits_where_its_heatmap_peaks():
    keypoints = SpatialKeypoints(feature_shape=(1, 5, 9), num_keypoints=1, out_dim=4)
    with torch.no_grad():
        keypoints.softmax.nets.weight.fill_(50.0)
        keypoints.softmax.nets.bias.zero_()
    captured = {}
    keypoints.coordinates_proj.register_forward_hook(lambda _m, args, _out: captured.update(xy=args[0]))
    features = torch.zeros(2, 1, 5, 9)
    features[0, 0, 0, 8] = 1.0  # top right
    features[1, 0, 4, 0] = 1.0  # bottom left
    tokens = keypoints(features)
    assert tokens.shape == (2, 1, 4)
    torch.testing.assert_close(
        captured["xy"][:, 0], torch.tensor([[1.0, -1.0], [-1.0, 1.0]]), atol=1e-3, rtol=0
    )


def test_keypoint_tokens_reach_the_fuser_but_not_the_camera_grid():
    policy = tiny_policy(vision_keypoints=3)
    cameras = policy.model.vl_encoder.cameras
    grid, keypoints = cameras({"observation.image": torch.rand(2, 3, 32, 32)})
    assert grid.shape == (2, cameras.tokens_per_camera, 32)  # object pooling reads the grid layout unchanged
    assert keypoints.shape == (2, 3, 32)
    policy.train()
    # adaLN-Zero blocks start as identity (zero gates), so the context gets gradients from the second step on.
    optimizer = torch.optim.SGD(policy.get_optim_params(), lr=0.1)
    policy.forward(training_batch(policy.config))[0].backward()
    optimizer.step()
    optimizer.zero_grad(set_to_none=True)
    policy.forward(training_batch(policy.config, seed=1))[0].backward()
    heatmap_grad = policy.model.vl_encoder.cameras.tokenizer.keypoints.softmax.nets.weight.grad
    assert heatmap_grad is not None and heatmap_grad.abs().sum() > 0


def _camera_grid(policy) -> torch.Tensor:
    images = {"observation.image": torch.rand(2, 3, 32, 32, generator=torch.Generator().manual_seed(0))}
    return policy.model.vl_encoder.cameras(images).grid


def test_residual_blocks_start_as_the_cnn_without_them_and_then_learn():
    plain = tiny_policy()
    deeper = tiny_policy(cnn_stage_blocks=2)
    blocks = deeper.model.vl_encoder.cameras.tokenizer.stage_blocks
    assert [len(stage) for stage in blocks] == [2] * len(deeper.config.cnn_channels)
    missing, unexpected = deeper.load_state_dict(plain.state_dict(), strict=False)
    assert not unexpected and missing and all("stage_blocks" in n for n in missing)
    # Zero-initialised last norms: each block is the identity until trained.
    grid = _camera_grid(deeper)
    torch.testing.assert_close(grid, _camera_grid(plain))
    assert grid.shape[1] == deeper.model.vl_encoder.cameras.tokens_per_camera  # the same token grid

    deeper.train()
    optimizer = torch.optim.SGD(deeper.get_optim_params(), lr=0.1)
    # The DiT's adaLN-Zero gates pass no gradient to the encoder on the first step; on the second the
    # zero scales open, on the third the gradient reaches the blocks' first convolutions.
    for seed in range(3):
        optimizer.zero_grad(set_to_none=True)
        deeper.forward(training_batch(deeper.config, seed=seed))[0].backward()
        optimizer.step()
    for stage in blocks:
        first_conv = stage[0].residual[0].weight.grad
        assert first_conv is not None and first_conv.abs().sum() > 0
    assert not torch.allclose(_camera_grid(deeper), _camera_grid(plain))


def test_residual_blocks_need_the_cnn_backbone():
    with pytest.raises(ValueError, match="cnn_stage_blocks"):
        tiny_config(cnn_stage_blocks=1, vision_backbone="pretrained", pretrained_vision_model="x")
    with pytest.raises(ValueError, match="cnn_stage_blocks"):
        tiny_config(cnn_stage_blocks=-1)


def _random_modulation(head) -> None:
    """The zero-initialised modulation would hide every path through the norms at initialisation."""
    for block in head.blocks:
        torch.nn.init.normal_(block.modulation[1].weight, std=0.1)


def test_observation_conditioning_makes_every_block_depend_on_the_image():
    torch.manual_seed(0)
    policy = tiny_policy(dit_observation_conditioning=True)
    head = policy.model.action_head
    _random_modulation(head)
    state, noisy = torch.randn(1, 3), torch.randn(1, 4, 2)
    time, context = torch.full((1,), 0.5), torch.randn(1, 8, 32)
    for block in head.blocks:  # cut cross-attention: the context reaches the blocks only through the norms
        if block.cross:
            block.attn.out_proj.weight.data.zero_()
            block.attn.out_proj.bias.data.zero_()
    outputs = [head(state, noisy, time, c).velocity for c in (context, torch.randn(1, 8, 32))]
    assert not torch.allclose(outputs[0], outputs[1])

    plain = tiny_policy(dit_observation_conditioning=False).model.action_head
    _random_modulation(plain)
    for block in plain.blocks:
        if block.cross:
            block.attn.out_proj.weight.data.zero_()
            block.attn.out_proj.bias.data.zero_()
    outputs = [plain(state, noisy, time, c).velocity for c in (context, torch.randn(1, 8, 32))]
    torch.testing.assert_close(outputs[0], outputs[1])


def _actions_for_two_instructions(policy) -> tuple[torch.Tensor, torch.Tensor]:
    """The same frames, state and noise under two instructions naming different goal colours."""
    policy.eval()
    observation = inference_batch(policy.config)
    noise = torch.randn(2, policy.config.chunk_size, 2)
    blue = dict(observation, task=["push the puck to the blue goal"] * 2)
    green = dict(observation, task=["push the puck to the green goal"] * 2)
    return policy.predict_action_chunk(blue, noise=noise), policy.predict_action_chunk(green, noise=noise)


def test_instruction_conditioning_gives_the_words_a_path_around_the_encoder():
    torch.manual_seed(0)
    for enabled in (True, False):
        policy = tiny_policy(dit_instruction_conditioning=enabled)
        _random_modulation(policy.model.action_head)
        # Cut the encoder's language path: its vision-language tokens no longer depend on the words.
        policy.model.vl_encoder.language_proj[-1].weight.data.zero_()
        policy.model.vl_encoder.language_proj[-1].bias.data.zero_()
        blue, green = _actions_for_two_instructions(policy)
        if enabled:
            assert not torch.allclose(blue, green)
        else:
            torch.testing.assert_close(blue, green)


def test_instruction_conditioned_head_refuses_a_call_without_the_instruction():
    head = tiny_policy(dit_instruction_conditioning=True).model.action_head
    with pytest.raises(ValueError, match="instruction"):
        head(torch.randn(1, 3), torch.randn(1, 4, 2), torch.full((1,), 0.5), torch.randn(1, 8, 32))


def _camera_tokens_for_two_instructions(policy) -> tuple[torch.Tensor, torch.Tensor]:
    """The encoder's camera tokens of the same frames under two instructions naming different goals."""
    images = {"observation.image": torch.rand(2, 3, 32, 32, generator=torch.Generator().manual_seed(0))}
    tokens = []
    for text in ("reach the blue target", "reach the green target"):
        language = policy.model.instructions([text] * 2, torch.device("cpu"))
        tokens.append(policy.model.vl_encoder(images, *language, return_camera_tokens=True)[1])
    return tokens[0], tokens[1]


def test_vision_instruction_conditioning_lets_the_words_change_what_the_cnn_sees():
    plain = tiny_policy()
    blue, green = _camera_tokens_for_two_instructions(plain)
    torch.testing.assert_close(blue, green)  # without it the camera tokens are the scene alone

    conditioned = tiny_policy(vision_instruction_conditioning=True)
    films = conditioned.model.vl_encoder.cameras.tokenizer.stage_film
    assert len(films) == len(conditioned.config.cnn_channels)
    # Zero-initialised FiLM: at the start the conditioned CNN computes what the plain one does.
    missing, unexpected = conditioned.load_state_dict(plain.state_dict(), strict=False)
    assert not unexpected and missing and all("film" in n or "instruction_condition" in n for n in missing)
    blue, green = _camera_tokens_for_two_instructions(conditioned)
    torch.testing.assert_close(blue, _camera_tokens_for_two_instructions(plain)[0])
    torch.testing.assert_close(blue, green)
    for film in films:  # as after training: now the words reach the image tokens
        torch.nn.init.normal_(film.weight, std=0.5)
    blue, green = _camera_tokens_for_two_instructions(conditioned)
    assert not torch.allclose(blue, green)


def test_vision_instruction_conditioning_needs_the_cnn_backbone():
    with pytest.raises(ValueError, match="vision_instruction_conditioning"):
        tiny_config(
            vision_instruction_conditioning=True, vision_backbone="pretrained", pretrained_vision_model="x"
        )
    tokenizer = tiny_policy(vision_instruction_conditioning=True).model.vl_encoder.cameras.tokenizer
    with pytest.raises(ValueError, match="condition"):
        tokenizer(torch.rand(1, 3, 32, 32))


def test_attention_pooling_starts_as_the_mean_and_ignores_padding():
    tokens = torch.randn(3, 5, 8)  # (B, T, E)
    valid = torch.tensor([[1, 1, 1, 1, 1], [1, 1, 0, 0, 0], [1, 0, 0, 0, 0]], dtype=torch.bool)
    pool = AttentionPooling(8)
    torch.testing.assert_close(pool(tokens, valid), pool_instruction(tokens, valid))
    torch.nn.init.normal_(pool.query)  # as after training: some words weigh more than others
    pooled = pool(tokens, valid)
    assert not torch.allclose(pooled[:2], pool_instruction(tokens, valid)[:2])
    torch.testing.assert_close(pooled[2], tokens[2, 0])  # one word: itself
    padded = tokens.clone()
    padded[~valid] = 100.0
    torch.testing.assert_close(pool(padded, valid), pooled)


def test_attention_pooled_film_reads_the_instruction_and_needs_the_film():
    policy = tiny_policy(vision_instruction_conditioning=True, vision_instruction_pooling="attention")
    encoder = policy.model.vl_encoder
    for film in encoder.cameras.tokenizer.stage_film:
        torch.nn.init.normal_(film.weight, std=0.5)
    before = _camera_tokens_for_two_instructions(policy)
    torch.nn.init.normal_(encoder.instruction_pool.query)  # a different pooling: different camera tokens
    after = _camera_tokens_for_two_instructions(policy)
    assert not torch.allclose(before[0], after[0]) and not torch.allclose(after[0], after[1])
    with pytest.raises(ValueError, match="vision_instruction_pooling.*vision_instruction_conditioning"):
        tiny_config(vision_instruction_pooling="attention")
    with pytest.raises(ValueError, match="vision_instruction_pooling.*\"mean\" or \"attention\""):
        tiny_config(vision_instruction_conditioning=True, vision_instruction_pooling="max")


OPTION_WEIGHTS = (
    "keypoints", "observation_embed", "instruction_embed", "stage_film", "instruction_condition",
    "instruction_pool", "stage_blocks",
)


def test_the_options_only_add_their_own_weights():
    names = set(tiny_policy(dit_observation_conditioning=False).state_dict())
    assert not any(option in n for n in names for option in OPTION_WEIGHTS)
    # observation conditioning is the default
    extended = set(
        tiny_policy(
            vision_keypoints=2, dit_instruction_conditioning=True, vision_instruction_conditioning=True,
            vision_instruction_pooling="attention", cnn_stage_blocks=1,
        ).state_dict()
    )
    added = extended - names
    assert added and all(any(option in n for option in OPTION_WEIGHTS) for n in added)
    assert names <= extended


def test_options_train_infer_and_round_trip(tmp_path):
    policy = tiny_policy(
        vision_keypoints=2, dit_instruction_conditioning=True, vision_instruction_conditioning=True,
        vision_instruction_pooling="attention", cnn_stage_blocks=1,
    )
    policy.train()
    loss, info = policy.forward(training_batch(policy.config))
    assert torch.isfinite(loss) and all(isinstance(v, float) for v in info.values())
    policy.eval()
    observation = inference_batch(policy.config)
    noise = torch.randn(2, policy.config.chunk_size, 2)
    policy.save_pretrained(tmp_path)
    loaded = type(policy).from_pretrained(tmp_path)
    loaded.eval()
    torch.testing.assert_close(
        policy.predict_action_chunk(observation, noise=noise),
        loaded.predict_action_chunk(observation, noise=noise),
    )


def test_keypoints_need_the_cnn_backbone():
    with pytest.raises(ValueError, match="vision_keypoints"):
        tiny_config(vision_keypoints=4, vision_backbone="pretrained", pretrained_vision_model="x")
    with pytest.raises(ValueError, match="vision_keypoints"):
        tiny_config(vision_keypoints=-1)


def test_zero_inference_noise_samples_deterministically():
    policy = tiny_policy(inference_noise_scale=0.0).eval()
    observation = inference_batch(policy.config)
    first = policy.predict_action_chunk(observation)
    torch.manual_seed(123)
    torch.testing.assert_close(first, policy.predict_action_chunk(observation))
    stochastic = tiny_policy().eval()
    assert not torch.equal(
        stochastic.predict_action_chunk(observation), stochastic.predict_action_chunk(observation)
    )


def test_most_coherent_picks_each_elements_candidate_closest_to_its_plan():
    planned = torch.randn(2, 3, 4)  # (B, L, A)
    candidates = torch.randn(2, 5, 6, 4) * 3  # (B, N, T, A)
    candidates[0, 3, :3] = planned[0] + 0.01
    candidates[1, 1, :3] = planned[1] - 0.01
    candidates[1, 4, 3:] = planned[1]  # the steps after the plan are not what is compared
    assert most_coherent(candidates, planned).tolist() == [3, 1]
    with pytest.raises(ValueError, match="L <= T"):
        most_coherent(candidates, torch.randn(2, 7, 4))


def test_candidates_continue_the_plan_more_closely_than_one_sample():
    """Of 8 candidates the kept chunk starts nearer the previous chunk's unexecuted actions than one sample
    does, on the same weights and observations."""
    observation = inference_batch(tiny_config())
    one, eight = tiny_policy().eval(), tiny_policy(inference_candidates=8).eval()
    distances = {1: [], 8: []}
    for seed in range(10):
        for candidates, policy in ((1, one), (8, eight)):
            torch.manual_seed(seed)
            first = policy.predict_action_chunk(observation)  # (B, T, A)
            planned = first[:, policy.config.n_action_steps :]
            second = policy.predict_action_chunk(observation, planned=planned)
            distances[candidates].append((second[:, : planned.shape[1]] - planned).pow(2).mean().item())
            assert policy.last_future_activations.shape[0] == first.shape[0]
    assert sum(distances[8]) < 0.5 * sum(distances[1])


def test_select_action_hands_each_chunk_the_plan_of_the_last_and_reset_forgets_it():
    policy = tiny_policy(inference_candidates=4).eval()
    observation = inference_batch(policy.config)
    executed = policy.config.n_action_steps
    torch.manual_seed(3)
    first = policy.predict_action_chunk(observation)
    second = policy.predict_action_chunk(observation, planned=first[:, executed:])
    unplanned = policy.predict_action_chunk(observation)
    policy.reset()
    torch.manual_seed(3)
    acted = torch.stack([policy.select_action(observation) for _ in range(2 * executed)], dim=1)
    torch.testing.assert_close(acted, torch.cat([first[:, :executed], second[:, :executed]], dim=1))
    policy.reset()  # a new episode's first chunk is one sample, as without candidates
    torch.testing.assert_close(policy.select_action(observation), unplanned[:, 0])
    with pytest.raises(ValueError, match="`planned` has shape"):
        policy.predict_action_chunk(observation, planned=first)
    with pytest.raises(ValueError, match="inference_candidates"):
        tiny_config(inference_candidates=0)
    with pytest.raises(ValueError, match="inference_candidates"):
        tiny_config(inference_candidates=2, n_action_steps=4, chunk_size=4)


@pytest.mark.parametrize("context", ["future_tokens", "future_sequence"])
def test_future_token_context_reads_the_scene_only_through_the_future_tokens(context):
    torch.manual_seed(0)
    head = tiny_policy(action_context=context, alignment_layer=2).model.action_head
    _random_modulation(head)
    state, noisy, time = torch.randn(1, 3), torch.randn(1, 4, 2), torch.full((1,), 0.5)
    first, second = torch.randn(1, 8, 32), torch.randn(1, 8, 32)
    seen, unseen = head(state, noisy, time, first), head(state, noisy, time, second)
    assert not torch.allclose(seen.velocity, unseen.velocity)  # the scene gets through
    # Move the second scene's future tokens onto the first's: its actions become the first's.
    offset = seen.future_activations - unseen.future_activations
    moved = head(state, noisy, time, second, future_token_offset=offset)
    torch.testing.assert_close(moved.future_activations, seen.future_activations)
    torch.testing.assert_close(moved.velocity, seen.velocity)

    # With the default context the actions read the scene directly, so the same move leaves them different.
    plain = tiny_policy().model.action_head
    _random_modulation(plain)
    seen, unseen = plain(state, noisy, time, first), plain(state, noisy, time, second)
    offset = seen.future_activations - unseen.future_activations
    moved = plain(state, noisy, time, second, future_token_offset=offset)
    torch.testing.assert_close(moved.future_activations, seen.future_activations)
    assert not torch.allclose(moved.velocity, seen.velocity)


@pytest.mark.parametrize("context", ["future_tokens", "future_sequence"])
def test_future_token_context_world_blocks_ignore_the_noise_and_time(context):
    torch.manual_seed(0)
    head = tiny_policy(action_context=context, alignment_layer=2).model.action_head
    _random_modulation(head)
    state, context = torch.randn(2, 3), torch.randn(2, 8, 32)
    outputs = [head(state, torch.randn(2, 4, 2), torch.rand(2), context) for _ in range(2)]
    torch.testing.assert_close(outputs[0].future_activations, outputs[1].future_activations)
    assert not torch.allclose(outputs[0].velocity, outputs[1].velocity)
    shared = {id(p) for p in head.shared_parameters()}
    assert id(head.action_position) not in shared and id(head.future_tokens) in shared
    assert all(id(p) not in shared for p in head.blocks[-1].parameters())


@pytest.mark.parametrize("context", ["future_tokens", "future_sequence"])
def test_future_token_context_trains_with_mgda_and_round_trips(tmp_path, context):
    policy = tiny_policy(action_context=context, alignment_layer=2, loss_weighting="mgda_ub")
    policy.train()
    loss, info = policy.forward(training_batch(policy.config))
    loss.backward()
    assert torch.isfinite(loss) and info["weight_fm"] > 0
    assert policy.model.action_head.action_position.grad.abs().sum() > 0
    policy.eval()
    observation = inference_batch(policy.config)
    noise = torch.randn(2, policy.config.chunk_size, 2)
    policy.save_pretrained(tmp_path)
    loaded = type(policy).from_pretrained(tmp_path).eval()
    assert loaded.config.action_context == context
    torch.testing.assert_close(
        policy.predict_action_chunk(observation, noise=noise),
        loaded.predict_action_chunk(observation, noise=noise),
    )


def test_future_token_context_needs_future_tokens_and_blocks_after_the_alignment_layer():
    with pytest.raises(ValueError, match="action_context"):
        tiny_config(action_context="scene")
    with pytest.raises(ValueError, match="action_context"):
        tiny_config(action_context="future_tokens", alignment_layer=4)  # dit_layers=4: no action blocks
    with pytest.raises(ValueError, match="action_context"):
        tiny_config(action_context="future_tokens", alignment_layer=3)  # block 3 self-attends only
    assert tiny_config(action_context="future_sequence", alignment_layer=3).alignment_layer == 3  # it reads
    with pytest.raises(ValueError, match="action_context"):
        tiny_config(action_context="future_sequence", alignment_layer=4)
    with pytest.raises(ValueError, match="action_context"):
        tiny_config(
            action_context="future_tokens",
            alignment_layer=2,
            num_future_tokens=0,
            global_alignment=False,
            object_alignment=False,
        )
