"""Policy configurations by preset name.

A preset fixes the frozen VLM (a PaliGemma: SigLIP vision tower + linear projector + Gemma LM) and the action
expert (a Gemma-architecture stack with its own width and MLP, and the LM's depth, heads, KV heads and head dim, so
that the two stacks can share one attention per layer). `tiny` is for tests, `small` for CPU experiments, `paper`
is pi0's PaliGemma 3B (gemma_2b + SigLIP So400m/14) with the gemma_300m expert, loaded from a local folder.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, replace

from egolake.errors import EgolakeError

MAX_DIM = 32  # state and action are zero-padded to this many dims after normalization (pi0)
CAMERA_SLOTS = 2  # image slots of every preset; a source with fewer cameras masks the missing ones


@dataclass(frozen=True)
class VisionConfig:
    image_size: int
    patch_size: int
    hidden_size: int
    num_layers: int
    num_heads: int
    intermediate_size: int
    # How pixels become patch tokens: 'patch' (SigLIP's linear embedding of each patch) or 'conv' (a hybrid ViT's
    # stride-2 convolutions down to the patch grid, tasks/policy/model.py ConvStem)
    stem: str = "patch"

    @property
    def tokens_per_image(self) -> int:
        return (self.image_size // self.patch_size) ** 2


@dataclass(frozen=True)
class StackConfig:
    """One Gemma-architecture transformer stack."""

    width: int
    mlp: int
    depth: int
    num_heads: int
    num_kv_heads: int
    head_dim: int


@dataclass(frozen=True)
class PolicyConfig:
    preset: str
    vision: VisionConfig
    lm: StackConfig
    expert_width: int
    expert_mlp: int
    vocab_size: int
    tokenizer: str = "bytes"  # 'bytes' (offline, built in) or 'vlm' (the tokenizer saved beside the VLM weights)
    max_tokens: int = 48  # prompt length (pi0: 48)
    num_cameras: int = CAMERA_SLOTS
    chunk: int = 50  # action horizon H
    n_action_steps: int = 10  # executed per prediction by the evaluator (receding horizon)
    state_dim: int = MAX_DIM
    action_dim: int = MAX_DIM
    num_sampling_steps: int = 10
    vlm_path: str | None = None  # local folder with a saved PaliGemma (paper); None = random initialization
    # Train the vision tower and projector (the LM stays frozen). Off as in the paper, whose VLM is pre-trained;
    # a random-initialized VLM's frozen image features carry too little for the expert to locate objects.
    train_vision: bool = False

    @property
    def prefix_length(self) -> int:
        """Tokens of the prefix: every camera slot's image tokens, then the prompt."""
        return self.num_cameras * self.vision.tokens_per_image + self.max_tokens

    @property
    def expert(self) -> StackConfig:
        return replace(self.lm, width=self.expert_width, mlp=self.expert_mlp)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "PolicyConfig":
        d = dict(d)
        return cls(**{**d, "vision": VisionConfig(**d["vision"]), "lm": StackConfig(**d["lm"])})


BYTE_VOCAB = 260  # 256 bytes + pad, bos, eos, rounded up (tasks/policy/tokenizer.py)

PRESETS: dict[str, PolicyConfig] = {
    "tiny": PolicyConfig(
        preset="tiny",
        vision=VisionConfig(image_size=32, patch_size=8, hidden_size=32, num_layers=2, num_heads=2,
                            intermediate_size=64),
        lm=StackConfig(width=64, mlp=128, depth=2, num_heads=4, num_kv_heads=1, head_dim=16),
        expert_width=32, expert_mlp=64, vocab_size=BYTE_VOCAB, max_tokens=24, chunk=10, n_action_steps=5,
    ),
    # Sized for CPU experiments: the mixture comparison trains 7 runs and 4 evaluations in about an hour on 2 cores.
    # The chunk is 1 s of the sim's 10 Hz, as pi0's 50 steps are 1 s at 50 Hz (50 steps here would be 5 s, longer
    # than a whole demo).
    "small": PolicyConfig(
        preset="small",
        vision=VisionConfig(image_size=96, patch_size=16, hidden_size=128, num_layers=4, num_heads=4,
                            intermediate_size=512),
        lm=StackConfig(width=128, mlp=512, depth=4, num_heads=4, num_kv_heads=1, head_dim=32),
        expert_width=128, expert_mlp=512, vocab_size=BYTE_VOCAB, max_tokens=48, chunk=10, n_action_steps=5,
    ),
    # PaliGemma 3B (pt-224): SigLIP So400m/14 at 224 px (256 tokens per image) and gemma_2b; expert gemma_300m.
    "paper": PolicyConfig(
        preset="paper",
        vision=VisionConfig(image_size=224, patch_size=14, hidden_size=1152, num_layers=27, num_heads=16,
                            intermediate_size=4304),
        lm=StackConfig(width=2048, mlp=16384, depth=18, num_heads=8, num_kv_heads=1, head_dim=256),
        expert_width=1024, expert_mlp=4096, vocab_size=257152, tokenizer="vlm", max_tokens=48, chunk=50,
        n_action_steps=10,
    ),
}


def preset(name: str, **overrides) -> PolicyConfig:
    if name not in PRESETS:
        raise EgolakeError(f"unknown preset '{name}'; choose from {', '.join(PRESETS)}")
    unknown = set(overrides) - set(PolicyConfig.__dataclass_fields__)
    if unknown:
        raise EgolakeError(f"unknown policy setting(s) {sorted(unknown)}")
    return replace(PRESETS[name], **overrides)
