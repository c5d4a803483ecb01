"""The pi0 model's math on tiny random configurations: the cached-prefix path against the joint forward, the
frozen VLM, the loss masks, memorization of one batch, the paper preset's size, and loading a saved VLM."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from tasks.policy.config import preset
from tasks.policy.model import Pi0, paligemma_config


def random_batch(cfg, batch: int = 3, seed: int = 0, action_dims: int = 7) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    size, h = cfg.vision.image_size, cfg.chunk
    token_mask = torch.zeros(batch, cfg.max_tokens, dtype=torch.bool)
    for i in range(batch):
        token_mask[i, : 4 + 3 * i] = True  # prompts of different lengths: padding inside the prefix
    action = torch.zeros(batch, h, cfg.action_dim)
    action[..., :action_dims] = torch.randn(batch, h, action_dims, generator=g)
    is_pad = torch.zeros(batch, h, dtype=torch.bool)
    is_pad[0, h // 2:] = True  # an episode that ends inside the chunk
    return {
        "images": torch.rand(batch, cfg.num_cameras, 3, size, size, generator=g) * 2 - 1,
        "image_mask": torch.tensor([[True, i % 2 == 0] for i in range(batch)]),  # some samples lack camera 2
        "tokens": torch.randint(3, 250, (batch, cfg.max_tokens), generator=g),
        "token_mask": token_mask,
        "state": torch.randn(batch, cfg.state_dim, generator=g),
        "action": action,
        "action_is_pad": is_pad,
        "action_dim_mask": (torch.arange(cfg.action_dim) < action_dims).float().expand(batch, -1),
        "noise": torch.randn(batch, h, cfg.action_dim, generator=g),
        "time": torch.rand(batch, generator=g) * 0.999 + 0.001,
    }


@pytest.fixture
def tiny():
    torch.manual_seed(0)
    return Pi0(preset("tiny")).eval()


def test_cached_prefix_equals_joint_forward(tiny):
    b = random_batch(tiny.cfg)
    x_t = b["time"][:, None, None] * b["noise"] + (1 - b["time"][:, None, None]) * b["action"]
    kv, valid = tiny.prefix_cache(b["images"], b["image_mask"], b["tokens"], b["token_mask"])
    cached = tiny.cached_velocity(kv, valid, b["state"], x_t, b["time"])
    joint = tiny.joint_velocity(b["images"], b["image_mask"], b["tokens"], b["token_mask"], b["state"], x_t, b["time"])
    assert cached.shape == (3, tiny.cfg.chunk, tiny.cfg.action_dim)
    assert torch.allclose(cached, joint, atol=1e-5, rtol=0)
    assert cached.abs().mean() > 0.1  # not trivially zero


def test_masks_hide_padding_and_later_blocks(tiny):
    b = random_batch(tiny.cfg)
    kv, valid = tiny.prefix_cache(b["images"], b["image_mask"], b["tokens"], b["token_mask"])
    velocity = tiny.cached_velocity(kv, valid, b["state"], b["noise"], b["time"])
    # padded prompt tokens and a masked camera change nothing
    tokens, images = b["tokens"].clone(), b["images"].clone()
    tokens[~b["token_mask"]] = 7
    images[~b["image_mask"]] = 0.3
    kv2, _ = tiny.prefix_cache(images, b["image_mask"], tokens, b["token_mask"])
    assert torch.allclose(tiny.cached_velocity(kv2, valid, b["state"], b["noise"], b["time"]), velocity, atol=1e-6)
    # the state token does not see the actions: the velocity at step 0 depends on the later actions only through
    # the action block, so changing action tokens changes the output while the prefix cache stays as it was
    noise = b["noise"].clone()
    noise[:, -1] += 1.0
    assert not torch.allclose(tiny.cached_velocity(kv, valid, b["state"], noise, b["time"]), velocity)
    kv3, _ = tiny.prefix_cache(b["images"], b["image_mask"], b["tokens"], b["token_mask"])
    assert all(torch.equal(a[0], c[0]) for a, c in zip(kv, kv3))


def test_loss_ignores_padded_dims_and_steps(tiny):
    b = random_batch(tiny.cfg)
    base = tiny.loss(b)
    perturbed = {**b, "action": b["action"].clone()}
    perturbed["action"][..., 7:] = 5.0  # padded dims
    perturbed["action"][0, tiny.cfg.chunk // 2:] = -3.0  # padded chunk steps of sample 0
    assert torch.equal(tiny.loss(perturbed), base)
    real = {**b, "action": b["action"].clone()}
    real["action"][1, 0, 0] += 1.0
    assert not torch.equal(tiny.loss(real), base)


def test_training_leaves_the_vlm_bit_identical(tiny):
    before = {k: v.clone() for k, v in tiny.vlm.state_dict().items()}
    tiny.train()
    optimizer = torch.optim.AdamW(tiny.trainable_parameters(), lr=1e-2)
    for step in range(3):
        loss = tiny.loss(random_batch(tiny.cfg, seed=step))
        optimizer.zero_grad()
        loss.backward()
        assert all(p.grad is None for p in tiny.vlm.parameters())
        optimizer.step()
    assert all(torch.equal(v, before[k]) for k, v in tiny.vlm.state_dict().items())
    assert all(p.grad is not None for p in tiny.trainable_parameters())
    assert not tiny.vlm.training


def test_tiny_memorizes_one_batch():
    torch.manual_seed(0)
    model = Pi0(preset("tiny", chunk=5)).train()
    batch = random_batch(model.cfg, batch=4)
    batch["action_is_pad"][:] = False
    optimizer = torch.optim.AdamW(model.trainable_parameters(), lr=3e-3)
    g = torch.Generator().manual_seed(1)
    beta = torch.distributions.Beta(torch.tensor(1.5), torch.tensor(1.0))
    for _ in range(600):
        batch["noise"] = torch.randn(batch["noise"].shape, generator=g)
        batch["time"] = beta.sample((4,)) * 0.999 + 0.001
        loss = model.loss(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    model.eval()
    sampled = model.sample_actions(batch["images"], batch["image_mask"], batch["tokens"], batch["token_mask"],
                                   batch["state"], torch.randn(batch["noise"].shape, generator=g))
    mse = float(((sampled[..., :7] - batch["action"][..., :7]) ** 2).mean())
    assert mse < 0.05, f"normalized MSE {mse:.3f} after 600 steps"


def test_paper_preset_parameter_counts():
    with torch.device("meta"):
        model = Pi0(preset("paper"))
    frozen = sum(p.numel() for p in model.vlm.parameters())
    expert = sum(p.numel() for p in model.trainable_parameters())
    assert 2.85e9 < frozen < 2.98e9, frozen  # PaliGemma 3B (pt-224)
    assert 0.30e9 < expert < 0.33e9, expert  # gemma_300m expert + projections
    assert model.cfg.vision.tokens_per_image == 256


def test_vlm_loads_from_a_local_folder(tmp_path):
    """The --vlm path: a PaliGemma saved with save_pretrained (and a tokenizer beside it) builds the policy with the
    folder's own dims and tokenizer, offline."""
    from tokenizers import Tokenizer, models, pre_tokenizers, trainers
    from transformers import PaliGemmaForConditionalGeneration, PreTrainedTokenizerFast

    from tasks.policy.train import TrainConfig, build_model

    cfg = preset("tiny")
    torch.manual_seed(3)
    saved = PaliGemmaForConditionalGeneration(paligemma_config(cfg))
    saved.save_pretrained(tmp_path / "vlm")
    words = Tokenizer(models.WordLevel(unk_token="<unk>"))
    words.pre_tokenizer = pre_tokenizers.Whitespace()
    words.train_from_iterator(["pick up the carrot", "place it into the pot"],
                              trainers.WordLevelTrainer(special_tokens=["<pad>", "<unk>", "<bos>"]))
    PreTrainedTokenizerFast(tokenizer_object=words, pad_token="<pad>", unk_token="<unk>",
                            bos_token="<bos>").save_pretrained(tmp_path / "vlm")

    model, policy_cfg, tokenizer = build_model(TrainConfig(data=[], out=str(tmp_path / "run"), preset="tiny",
                                                           vlm=str(tmp_path / "vlm")))
    assert policy_cfg.vlm_path == str(tmp_path / "vlm")
    assert all(torch.equal(a, b) for a, b in zip(model.vlm.state_dict().values(), saved.state_dict().values()))
    ids, mask = tokenizer.encode("Pick up the carrot")
    words_of_folder = PreTrainedTokenizerFast.from_pretrained(tmp_path / "vlm")("pick up the carrot\n")["input_ids"]
    assert ids[mask].tolist() == words_of_folder and len(words_of_folder) == 4  # the folder's word ids, not bytes
    b = random_batch(policy_cfg)
    assert np.isfinite(float(model.loss(b)))


def test_train_vision_trains_the_vision_tower_only(tmp_path):
    from tasks.policy import checkpoint as ckpt_io

    torch.manual_seed(0)
    model = Pi0(preset("tiny", train_vision=True)).train()
    lm_before = {k: v.clone() for k, v in model.lm.state_dict().items()}
    vision_before = {k: v.clone() for k, v in model.vlm.model.vision_tower.state_dict().items()}
    optimizer = torch.optim.AdamW(model.trainable_parameters(), lr=1e-2)
    loss = model.loss(random_batch(model.cfg))
    loss.backward()
    optimizer.step()
    assert all(torch.equal(v, lm_before[k]) for k, v in model.lm.state_dict().items())
    assert any(not torch.equal(v, vision_before[k]) for k, v in model.vlm.model.vision_tower.state_dict().items())
    saved = ckpt_io.trained_state(model)
    assert any(k.startswith("vlm.model.vision_tower.") for k in saved)
    assert not any(k.startswith("vlm.model.language_model.") for k in saved)


def test_a_conv_stem_turns_pixels_into_the_same_patch_grid_and_survives_a_save(tmp_path):
    """The hybrid tower: stride-2 convolutions down to the patch grid instead of one linear map of each patch, with
    the same tokens per image; saved with save_pretrained and loaded back (transformers does not know the stem), it
    gives the same features; the config it loads with says 'conv'."""
    from dataclasses import replace

    from egolake.errors import EgolakeError
    from tasks.policy.model import ConvStem, config_for_vlm, load_vlm

    tiny = preset("tiny")
    cfg = replace(tiny, vision=replace(tiny.vision, stem="conv"))
    torch.manual_seed(0)
    model = Pi0(cfg)
    stem = model.vlm.model.vision_tower.vision_model.embeddings.patch_embedding
    assert isinstance(stem, ConvStem)
    assert [m.stride for m in stem.layers if isinstance(m, torch.nn.Conv2d)] == [(2, 2)] * 3 + [(1, 1)]  # 32 px / 8
    pixels = torch.rand(2, 3, 32, 32) * 2 - 1
    features = model.vlm.model.vision_tower(pixel_values=pixels).last_hidden_state
    assert features.shape == (2, cfg.vision.tokens_per_image, cfg.vision.hidden_size) == (2, 16, 32)
    model.vlm.save_pretrained(tmp_path / "vlm")
    loaded = load_vlm(str(tmp_path / "vlm"))
    assert torch.equal(loaded.model.vision_tower(pixel_values=pixels).last_hidden_state, features)
    assert config_for_vlm(tiny, loaded, str(tmp_path / "vlm")).vision.stem == "conv"
    assert np.isfinite(Pi0(config_for_vlm(tiny, loaded, "x"), vlm=loaded).loss(random_batch(cfg)).item())
    with pytest.raises(EgolakeError, match="power of two, not 14"):
        ConvStem(14, 32)


def test_a_conv_stem_vlm_without_its_stem_weights_or_with_an_unknown_stem_is_refused(tmp_path):
    from dataclasses import replace

    from safetensors.torch import load_file, save_file

    from egolake.errors import EgolakeError
    from tasks.policy.model import load_vlm

    tiny = preset("tiny")
    Pi0(replace(tiny, vision=replace(tiny.vision, stem="conv"))).vlm.save_pretrained(tmp_path / "vlm")
    weights = tmp_path / "vlm" / "model.safetensors"
    save_file({k: v for k, v in load_file(weights).items() if "patch_embedding.layers.6." not in k}, weights,
              metadata={"format": "pt"})
    with pytest.raises(EgolakeError, match=r"conv stem, but its weights lack layers\.6\.bias, layers\.6\.weight"):
        load_vlm(str(tmp_path / "vlm"))
    config = tmp_path / "vlm" / "config.json"
    config.write_text(config.read_text().replace('"egolake_stem": "conv"', '"egolake_stem": "cnn"'))
    unknown = r"config\.json, field vision_config\.egolake_stem: vision stem 'cnn' unknown"
    with pytest.raises(EgolakeError, match=unknown):
        load_vlm(str(tmp_path / "vlm"))
