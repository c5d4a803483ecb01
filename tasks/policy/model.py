"""pi0 on a frozen PaliGemma (../shared/reference/pi0.md), built from stock transformers modules.

Two Gemma-architecture stacks share one attention per layer: the VLM's language model runs the prefix (image
tokens + prompt tokens), the action expert runs the suffix (one state token + H noisy-action tokens). Each token
uses its own stack's norms, projections and MLP; keys and values are concatenated along the sequence. The mask is
block-causal over three blocks, prefix | state | actions: a token sees every token of its own and earlier blocks.

Nothing in the prefix sees the suffix, so the prefix's per-layer keys/values do not depend on it. With the VLM
frozen (this paper), the prefix runs once per batch without gradients and the expert attends over
[cached prefix K/V ; its own K/V]; `joint_velocity` runs both stacks together and must agree (a test holds it).

Flow matching (t = 1 is pure noise): x_t = t * noise + (1 - t) * actions, target u = noise - actions; sampling
integrates dx/dt = v from t = 1 to 0 in Euler steps.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import replace
from pathlib import Path

import torch
import torch.nn.functional as F
from safetensors import safe_open
from torch import nn
from transformers import GemmaConfig, PaliGemmaConfig, PaliGemmaForConditionalGeneration
from transformers.utils import logging as transformers_logging
from transformers.models.gemma.modeling_gemma import (
    GemmaDecoderLayer,
    GemmaRMSNorm,
    GemmaRotaryEmbedding,
    apply_rotary_pos_emb,
    repeat_kv,
)

from egolake.errors import EgolakeError
from tasks.policy.config import PolicyConfig, StackConfig, VisionConfig

PREFIX, STATE, ACTIONS = 0, 1, 2  # attention blocks
TIME_MIN_PERIOD, TIME_MAX_PERIOD = 4e-3, 4.0
STEM_KEY = "egolake_stem"  # in the vision config: how pixels become patch tokens (VisionConfig.stem)
STEMS = ("patch", "conv")


def gemma_config(stack: StackConfig, vocab_size: int) -> GemmaConfig:
    return GemmaConfig(vocab_size=vocab_size, hidden_size=stack.width, intermediate_size=stack.mlp,
                       num_hidden_layers=stack.depth, num_attention_heads=stack.num_heads,
                       num_key_value_heads=stack.num_kv_heads, head_dim=stack.head_dim,
                       hidden_activation="gelu_pytorch_tanh")


def paligemma_config(cfg: PolicyConfig) -> PaliGemmaConfig:
    v = cfg.vision
    # STEM_KEY is not SigLIP's; transformers keeps it in config.json, so a saved VLM says how to rebuild its stem
    vision = dict(model_type="siglip_vision_model", hidden_size=v.hidden_size, intermediate_size=v.intermediate_size,
                  num_hidden_layers=v.num_layers, num_attention_heads=v.num_heads, patch_size=v.patch_size,
                  image_size=v.image_size, projection_dim=cfg.lm.width, **{STEM_KEY: v.stem})
    text = gemma_config(cfg.lm, cfg.vocab_size).to_dict()
    return PaliGemmaConfig(vision_config=vision, text_config=text, projection_dim=cfg.lm.width,
                           hidden_size=cfg.lm.width, vocab_size=cfg.vocab_size, image_token_index=cfg.vocab_size - 1)


class ConvStem(nn.Module):
    """A hybrid ViT's stem in place of SigLIP's linear patch embedding: 3 x 3 stride-2 convolutions from the image
    down to the patch grid, then a 1 x 1 one to the tower's width (Xiao et al. 2021, "Early convolutions help
    transformers see better"). At 96 px the food is 3-6 pixels across, a sliver of its 16-pixel patch: one linear map
    of the patch's pixels mixes it with the table, where the convolutions find it first and then pass on where it is
    in the patch (docs/experiments.md, session 19)."""

    def __init__(self, patch_size: int, width: int, channels: int = 32):
        super().__init__()
        halvings = patch_size.bit_length() - 1
        if patch_size != 1 << halvings:
            raise EgolakeError(f"the conv stem halves the image down to the patch grid, so the patch size must be a "
                               f"power of two, not {patch_size}")
        widths = [3] + [min(width, channels << i) for i in range(halvings)]
        layers: list[nn.Module] = []
        for c_in, c_out in zip(widths, widths[1:]):
            layers += [nn.Conv2d(c_in, c_out, 3, stride=2, padding=1), nn.GELU()]
        self.layers = nn.Sequential(*layers, nn.Conv2d(widths[-1], width, 1))

    @property
    def weight(self) -> torch.Tensor:  # SiglipVisionEmbeddings casts its input to this tensor's dtype
        return self.layers[-1].weight

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        return self.layers(pixels)


def vision_stem(config: PaliGemmaConfig) -> str:
    stem = getattr(config.vision_config, STEM_KEY, "patch")
    if stem not in STEMS:
        raise EgolakeError(f"vision stem '{stem}' unknown; choose from {', '.join(STEMS)}")
    return stem


def install_stem(vlm: PaliGemmaForConditionalGeneration) -> PaliGemmaForConditionalGeneration:
    """Put the stem the VLM's config names into its vision tower (SigLIP's own linear embedding is 'patch')."""
    if vision_stem(vlm.config) == "conv":
        v = vlm.config.vision_config
        embeddings = vlm.model.vision_tower.vision_model.embeddings
        embeddings.patch_embedding = ConvStem(v.patch_size, v.hidden_size).to(embeddings.position_embedding.weight)
    return vlm


def build_vlm(cfg: PolicyConfig) -> PaliGemmaForConditionalGeneration:
    """A randomly initialized VLM of the preset."""
    return install_stem(PaliGemmaForConditionalGeneration(paligemma_config(cfg)))


def time_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding of the flow time, periods from TIME_MIN_PERIOD to TIME_MAX_PERIOD (pi0)."""
    fraction = torch.linspace(0.0, 1.0, dim // 2, dtype=torch.float64, device=t.device)
    period = TIME_MIN_PERIOD * (TIME_MAX_PERIOD / TIME_MIN_PERIOD) ** fraction
    angle = (2 * math.pi / period)[None, :] * t.double()[:, None]
    return torch.cat([torch.sin(angle), torch.cos(angle)], dim=-1).float()


def block_mask(q_blocks: torch.Tensor, k_blocks: torch.Tensor, k_valid: torch.Tensor) -> torch.Tensor:
    """(B, 1, Lq, Lk) boolean: query i sees key j when j's block is not later than i's and j is a real token."""
    return ((k_blocks[:, None, :] <= q_blocks[:, :, None]) & k_valid[:, None, :])[:, None]


class Pi0(nn.Module):
    def __init__(self, cfg: PolicyConfig, vlm: PaliGemmaForConditionalGeneration | None = None):
        super().__init__()
        self.cfg = cfg
        self.vlm = vlm if vlm is not None else build_vlm(cfg)
        self.vlm.requires_grad_(False)
        if cfg.train_vision:
            self.vlm.model.vision_tower.requires_grad_(True)
            self.vlm.model.multi_modal_projector.requires_grad_(True)
        expert = gemma_config(cfg.expert, cfg.vocab_size)
        self.expert_layers = nn.ModuleList(GemmaDecoderLayer(expert, i) for i in range(cfg.lm.depth))
        self.expert_norm = GemmaRMSNorm(cfg.expert_width, eps=expert.rms_norm_eps)
        self.rotary = GemmaRotaryEmbedding(expert)  # depends on head_dim and rope theta only, shared by both stacks
        w = cfg.expert_width
        self.state_proj = nn.Linear(cfg.state_dim, w)
        self.action_in_proj = nn.Linear(cfg.action_dim, w)
        self.action_time_mlp_in = nn.Linear(2 * w, w)
        self.action_time_mlp_out = nn.Linear(w, w)
        self.action_out_proj = nn.Linear(w, cfg.action_dim)

    # ------------------------------------------------------------------ the frozen VLM
    @property
    def lm(self):
        return self.vlm.model.language_model

    def train(self, mode: bool = True):
        super().train(mode)
        self.vlm.eval()  # frozen: no dropout, whatever the trainer asks
        return self

    def trainable_parameters(self) -> list[nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]

    def embed_images(self, images: torch.Tensor) -> torch.Tensor:
        """SigLIP then the projector, per camera: (B, N, 3, S, S) in [-1, 1] -> (B, N * tokens per image, w)."""
        features = self.vlm.model.vision_tower(pixel_values=images.flatten(0, 1)).last_hidden_state
        return self.vlm.model.multi_modal_projector(features).reshape(images.shape[0], -1, self.cfg.lm.width)

    def embed_prefix(self, images: torch.Tensor, image_mask: torch.Tensor, tokens: torch.Tensor,
                     token_mask: torch.Tensor, image_tokens: torch.Tensor | None = None
                     ) -> tuple[torch.Tensor, torch.Tensor]:
        """Image tokens (embed_images, or `image_tokens` where the caller has them already) then prompt tokens
        (scaled by sqrt(width), as Gemma does). images: (B, N, 3, S, S) in [-1, 1]; image_mask (B, N); tokens,
        token_mask (B, T). Returns (B, L, w), (B, L)."""
        image_tokens = self.embed_images(images) if image_tokens is None else image_tokens
        per_image = image_tokens.shape[1] // images.shape[1]
        text = self.lm.embed_tokens(tokens) * math.sqrt(self.cfg.lm.width)
        valid = torch.cat([image_mask.repeat_interleave(per_image, dim=1), token_mask], dim=1)
        return torch.cat([image_tokens, text.to(image_tokens.dtype)], dim=1), valid

    # ------------------------------------------------------------------ the expert's inputs and outputs
    def embed_suffix(self, state: torch.Tensor, noisy_actions: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """One state token, then H action tokens fused with the time: Linear(2w->w), swish, Linear(w->w)."""
        state_token = self.state_proj(state)[:, None]
        actions = self.action_in_proj(noisy_actions)
        time = time_embedding(t, self.cfg.expert_width).to(actions.dtype)[:, None].expand_as(actions)
        fused = self.action_time_mlp_out(F.silu(self.action_time_mlp_in(torch.cat([actions, time], dim=-1))))
        return torch.cat([state_token, fused], dim=1)

    def suffix_blocks(self, batch: int, device) -> torch.Tensor:
        blocks = torch.full((self.cfg.chunk + 1,), ACTIONS, dtype=torch.long, device=device)
        blocks[0] = STATE
        return blocks.expand(batch, -1)

    def velocity_head(self, suffix_out: torch.Tensor) -> torch.Tensor:
        return self.action_out_proj(self.expert_norm(suffix_out[:, 1:]))

    # ------------------------------------------------------------------ the shared-attention transformer
    def run_stacks(self, stacks: list[nn.ModuleList], hiddens: list[torch.Tensor], positions: torch.Tensor,
                   mask: torch.Tensor, cache: list[tuple[torch.Tensor, torch.Tensor]] | None = None):
        """Run several stacks layer by layer with one joint attention over the concatenation of their tokens
        (after the cached keys/values of earlier tokens, when given). Returns each stack's outputs and the keys/values
        of every layer (RoPE applied, before the KV heads are repeated)."""
        cos, sin = self.rotary(hiddens[0], positions)
        lengths = [h.shape[1] for h in hiddens]
        head_dim = self.cfg.lm.head_dim
        kv_out = []
        for depth in range(self.cfg.lm.depth):
            layers = [stack[depth] for stack in stacks]
            qs, ks, vs = [], [], []
            for layer, h in zip(layers, hiddens):
                x = layer.input_layernorm(h)
                shape = (*x.shape[:2], -1, head_dim)
                qs.append(layer.self_attn.q_proj(x).view(shape).transpose(1, 2))
                ks.append(layer.self_attn.k_proj(x).view(shape).transpose(1, 2))
                vs.append(layer.self_attn.v_proj(x).view(shape).transpose(1, 2))
            q, k = apply_rotary_pos_emb(torch.cat(qs, dim=2), torch.cat(ks, dim=2), cos, sin)
            v = torch.cat(vs, dim=2)
            kv_out.append((k, v))
            if cache is not None:
                k, v = torch.cat([cache[depth][0], k], dim=2), torch.cat([cache[depth][1], v], dim=2)
            groups = self.cfg.lm.num_heads // self.cfg.lm.num_kv_heads
            attended = F.scaled_dot_product_attention(q, repeat_kv(k, groups), repeat_kv(v, groups), attn_mask=mask,
                                                      scale=head_dim ** -0.5)
            attended = attended.transpose(1, 2).flatten(2).split(lengths, dim=1)
            new_hiddens = []
            for layer, h, a in zip(layers, hiddens, attended):
                h = h + layer.self_attn.o_proj(a)
                new_hiddens.append(h + layer.mlp(layer.post_attention_layernorm(h)))
            hiddens = new_hiddens
        return hiddens, kv_out

    # ------------------------------------------------------------------ the two paths
    def prefix_cache(self, images, image_mask, tokens, token_mask, image_tokens=None):
        """The frozen prefix, run once without gradients: (per-layer K/V, valid mask). With `train_vision` the
        gradients flow back through the frozen LM into the vision tower while training."""
        with torch.set_grad_enabled(self.cfg.train_vision and self.training and torch.is_grad_enabled()):
            prefix, valid = self.embed_prefix(images, image_mask, tokens, token_mask, image_tokens)
            positions = torch.cumsum(valid.long(), dim=1) - 1
            blocks = torch.full_like(positions, PREFIX)
            _, kv = self.run_stacks([self.lm.layers], [prefix], positions, block_mask(blocks, blocks, valid))
        return kv, valid

    def cached_velocity(self, kv, prefix_valid, state, noisy_actions, t) -> torch.Tensor:
        """The expert over [cached prefix K/V ; its own K/V]."""
        suffix = self.embed_suffix(state, noisy_actions, t)
        b, length = suffix.shape[:2]
        positions = prefix_valid.sum(dim=1, keepdim=True) + torch.arange(length, device=suffix.device)[None]
        q_blocks = self.suffix_blocks(b, suffix.device)
        k_blocks = torch.cat([torch.full_like(prefix_valid, PREFIX, dtype=torch.long), q_blocks], dim=1)
        k_valid = torch.cat([prefix_valid, torch.ones_like(q_blocks, dtype=torch.bool)], dim=1)
        (out,), _ = self.run_stacks([self.expert_layers], [suffix], positions, block_mask(q_blocks, k_blocks, k_valid),
                                    cache=kv)
        return self.velocity_head(out)

    def joint_velocity(self, images, image_mask, tokens, token_mask, state, noisy_actions, t) -> torch.Tensor:
        """Both stacks over [prefix ; suffix] with the block-causal mask: pi0's training forward, for reference."""
        prefix, prefix_valid = self.embed_prefix(images, image_mask, tokens, token_mask)
        suffix = self.embed_suffix(state, noisy_actions, t)
        valid = torch.cat([prefix_valid, torch.ones(suffix.shape[:2], dtype=torch.bool, device=suffix.device)], dim=1)
        blocks = torch.cat([torch.full_like(prefix_valid, PREFIX, dtype=torch.long),
                            self.suffix_blocks(suffix.shape[0], suffix.device)], dim=1)
        positions = torch.cumsum(valid.long(), dim=1) - 1
        (_, out), _ = self.run_stacks([self.lm.layers, self.expert_layers], [prefix, suffix], positions,
                                      block_mask(blocks, blocks, valid))
        return self.velocity_head(out)

    # ------------------------------------------------------------------ flow matching
    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.loss(batch)

    def loss(self, batch: dict[str, torch.Tensor], joint: bool = False) -> torch.Tensor:
        """Per-sample flow-matching MSE over the real action dims and the real (not padded) chunk steps, averaged
        over the batch (so that data-parallel ranks with equal batches average to the global loss). The batch
        carries its own noise and time, drawn per sample from the sampler's seed. `joint` computes the velocity
        with the reference joint forward instead of the cached prefix (bench/train_speed.py compares them)."""
        noise, t = batch["noise"], batch["time"]
        weight = batch["action_dim_mask"][:, None, :] * (~batch["action_is_pad"])[:, :, None].to(noise.dtype)
        # padded entries are zeroed before they enter x_t: through the action tokens' attention they would
        # otherwise reach the velocity at real steps
        actions = batch["action"] * weight
        x_t = t[:, None, None] * noise + (1 - t[:, None, None]) * actions
        target = noise - actions
        if "prefix_keys" in batch:  # run once per frame before training (tasks/policy/train.py)
            if joint:
                raise EgolakeError("the joint forward needs the batch's images and prompt, not the frames' prefix")
            kv = list(zip(batch["prefix_keys"].unbind(1), batch["prefix_values"].unbind(1)))
            v = self.cached_velocity(kv, batch["prefix_valid"], batch["state"], x_t, t)
        else:
            prefix = (batch["images"], batch["image_mask"], batch["tokens"], batch["token_mask"])
            if joint:
                v = self.joint_velocity(*prefix, batch["state"], x_t, t)
            else:
                kv, valid = self.prefix_cache(*prefix)
                v = self.cached_velocity(kv, valid, batch["state"], x_t, t)
        per_sample = ((v.float() - target) ** 2 * weight).sum(dim=(1, 2)) / weight.sum(dim=(1, 2)).clamp(min=1)
        return per_sample.mean()

    @torch.no_grad()
    def sample_actions(self, images, image_mask, tokens, token_mask, state, noise: torch.Tensor) -> torch.Tensor:
        """Euler integration from t = 1 (the given noise) to t = 0; the prefix K/V computed once."""
        kv, valid = self.prefix_cache(images, image_mask, tokens, token_mask)
        steps = self.cfg.num_sampling_steps
        x, dt = noise, -1.0 / steps
        for i in range(steps):
            t = torch.full((x.shape[0],), 1.0 + i * dt, device=x.device)
            x = x + dt * self.cached_velocity(kv, valid, state, x, t).float()
        return x


VLM_RECORD = "egolake_vlm.json"  # written beside a VLM that egolake made (tasks/vlm/pretrain.py): names its tokenizer


def saved_tokenizer(path: str) -> str:
    """The tokenizer of a saved VLM folder: the one egolake's record names, else the PaliGemma tokenizer in it."""
    record = os.path.join(path, VLM_RECORD)
    if not os.path.isfile(record):
        return "vlm"
    try:
        with open(record) as f:
            return str(json.load(f)["tokenizer"])
    except (ValueError, KeyError, TypeError) as exc:
        raise EgolakeError(f"{record}: field 'tokenizer' unreadable ({type(exc).__name__}: {exc}); remake the VLM "
                           f"with `egolake vlm-pretrain`") from exc


def load_vlm(path: str, dtype: torch.dtype = torch.float32) -> PaliGemmaForConditionalGeneration:
    """A PaliGemma saved with save_pretrained (weights and config.json) in a local folder; nothing downloads. A conv
    stem (ConvStem), which transformers does not know, is rebuilt from the config and its weights read by name."""
    try:
        config = PaliGemmaConfig.from_pretrained(path, local_files_only=True)
    except OSError as exc:
        raise EgolakeError(f"--vlm {path}: no PaliGemma saved there ({exc})") from exc
    try:
        stem_name = vision_stem(config)
    except EgolakeError as exc:
        raise EgolakeError(f"--vlm {path}: config.json, field vision_config.{STEM_KEY}: {exc}") from exc
    if stem_name == "patch":
        return PaliGemmaForConditionalGeneration.from_pretrained(path, local_files_only=True, dtype=dtype)
    verbosity = transformers_logging.get_verbosity()
    transformers_logging.set_verbosity_error()  # it would warn of the stem's weights, which are read below
    try:
        vlm = PaliGemmaForConditionalGeneration.from_pretrained(path, local_files_only=True, dtype=dtype)
    finally:
        transformers_logging.set_verbosity(verbosity)
    stem = install_stem(vlm).model.vision_tower.vision_model.embeddings.patch_embedding
    marker = "embeddings.patch_embedding."
    saved = {}
    for file in sorted(Path(path).glob("*.safetensors")):
        with safe_open(str(file), "pt") as tensors:
            saved.update({key.split(marker, 1)[1]: tensors.get_tensor(key) for key in tensors.keys() if marker in key})
    missing = sorted(set(stem.state_dict()) - set(saved))
    if missing:
        raise EgolakeError(f"--vlm {path}: its config names a conv stem, but its weights lack {', '.join(missing)}; "
                           f"remake the VLM with `egolake vlm-pretrain`")
    stem.load_state_dict({key: saved[key] for key in stem.state_dict()})
    return vlm.to(dtype)


def config_for_vlm(cfg: PolicyConfig, vlm: PaliGemmaForConditionalGeneration, path: str) -> PolicyConfig:
    """The preset with the loaded VLM's own dims (vision tower, LM stack, vocabulary) and its tokenizer; the expert
    keeps the preset's width and MLP."""
    v, t = vlm.config.vision_config, vlm.config.text_config
    return replace(
        cfg, vlm_path=path, tokenizer=saved_tokenizer(path), vocab_size=t.vocab_size,
        vision=VisionConfig(image_size=v.image_size, patch_size=v.patch_size, hidden_size=v.hidden_size,
                            num_layers=v.num_hidden_layers, num_heads=v.num_attention_heads,
                            intermediate_size=v.intermediate_size, stem=vision_stem(vlm.config)),
        lm=StackConfig(width=t.hidden_size, mlp=t.intermediate_size, depth=t.num_hidden_layers,
                       num_heads=t.num_attention_heads, num_kv_heads=t.num_key_value_heads, head_dim=t.head_dim),
    )
