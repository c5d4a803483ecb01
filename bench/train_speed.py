"""pi0 training speed per preset on this machine: steps/s and samples/s of a full optimizer step, peak resident
memory, the share of a step spent in the frozen prefix (SigLIP + LM, no grad) vs the expert (forward + backward),
the speed-up of the cached-prefix path over the joint forward (both stacks over [prefix; suffix], pi0's
reference training forward), and the optimizer step when the prefix was run once per frame before training (the
trainer's default with a frozen VLM: the batch carries the frames' keys and values), all measured in the same
process. Each preset runs in its own process so that its peak
memory is its own. Random inputs of the preset's shapes (two cameras, full prompts, H-step chunks).

Usage: python bench/train_speed.py [--presets tiny,small] [--batch 8] [--steps 10]
Exits non-zero when a measurement fails."""
from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time


def random_batch(cfg, batch: int, torch):
    g = torch.Generator().manual_seed(0)
    size = cfg.vision.image_size
    return {
        "images": torch.rand(batch, cfg.num_cameras, 3, size, size, generator=g) * 2 - 1,
        "image_mask": torch.ones(batch, cfg.num_cameras, dtype=torch.bool),
        "tokens": torch.randint(3, 250, (batch, cfg.max_tokens), generator=g),
        "token_mask": torch.ones(batch, cfg.max_tokens, dtype=torch.bool),
        "state": torch.randn(batch, cfg.state_dim, generator=g),
        "action": torch.randn(batch, cfg.chunk, cfg.action_dim, generator=g),
        "action_is_pad": torch.zeros(batch, cfg.chunk, dtype=torch.bool),
        "action_dim_mask": torch.ones(batch, cfg.action_dim),
        "noise": torch.randn(batch, cfg.chunk, cfg.action_dim, generator=g),
        "time": torch.rand(batch, generator=g),
    }


def measure(preset_name: str, batch: int, steps: int) -> dict:
    import torch

    from tasks.policy.config import preset
    from tasks.policy.model import Pi0

    torch.manual_seed(0)
    cfg = preset(preset_name)
    model = Pi0(cfg).train()
    optimizer = torch.optim.AdamW(model.trainable_parameters(), lr=5e-5)
    b = random_batch(cfg, batch, torch)

    def timed(fn) -> float:
        fn()  # warm-up
        start = time.perf_counter()
        for _ in range(steps):
            fn()
        return (time.perf_counter() - start) / steps

    def step(joint: bool):
        def run():
            loss = model.loss(b, joint=joint)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
        return run

    x_t = b["time"][:, None, None] * b["noise"] + (1 - b["time"][:, None, None]) * b["action"]
    prefix_s = timed(lambda: model.prefix_cache(b["images"], b["image_mask"], b["tokens"], b["token_mask"]))
    kv, valid = model.prefix_cache(b["images"], b["image_mask"], b["tokens"], b["token_mask"])
    expert_s = timed(lambda: model.cached_velocity(kv, valid, b["state"], x_t, b["time"]).square().mean().backward())
    cached_s, joint_s = timed(step(False)), timed(step(True))
    once = {k: v for k, v in b.items() if k not in ("images", "image_mask", "tokens", "token_mask")}
    once.update(prefix_keys=torch.stack([k for k, _ in kv], 1), prefix_values=torch.stack([v for _, v in kv], 1),
                prefix_valid=valid)
    once_s = timed(lambda: (model.loss(once).backward(), optimizer.step(), optimizer.zero_grad(set_to_none=True)))
    return {
        "preset": preset_name, "batch": batch,
        "frozen_params_M": sum(p.numel() for p in model.vlm.parameters()) / 1e6,
        "trained_params_M": sum(p.numel() for p in model.trainable_parameters()) / 1e6,
        "prefix_tokens": cfg.prefix_length, "suffix_tokens": cfg.chunk + 1,
        "steps_per_s": 1 / cached_s, "samples_per_s": batch / cached_s,
        "prefix_share": prefix_s / (prefix_s + expert_s), "expert_share": expert_s / (prefix_s + expert_s),
        "joint_steps_per_s": 1 / joint_s, "cached_speedup": joint_s / cached_s,
        "once_steps_per_s": 1 / once_s, "once_speedup": cached_s / once_s,
        "peak_rss_MB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "threads": torch.get_num_threads(),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", default="tiny,small")
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(measure(args.child, args.batch, args.steps)))
        return 0
    failed = 0
    print(f"{'preset':8} {'params frozen/trained (M)':>26} {'steps/s':>8} {'samples/s':>10} {'prefix %':>9} "
          f"{'expert %':>9} {'joint steps/s':>14} {'cached speed-up':>16} {'prefix once: steps/s':>21} "
          f"{'speed-up':>9} {'peak RSS MB':>12}")
    for name in args.presets.split(","):
        done = subprocess.run([sys.executable, __file__, "--child", name, "--batch", str(args.batch), "--steps",
                               str(args.steps)], capture_output=True, text=True)
        if done.returncode:
            print(f"{name}: failed\n{done.stderr[-2000:]}", file=sys.stderr)
            failed += 1
            continue
        r = json.loads(done.stdout.strip().splitlines()[-1])
        print(f"{name:8} {r['frozen_params_M']:>12.2f} / {r['trained_params_M']:<11.2f} {r['steps_per_s']:>8.2f} "
              f"{r['samples_per_s']:>10.1f} {100 * r['prefix_share']:>8.1f}% {100 * r['expert_share']:>8.1f}% "
              f"{r['joint_steps_per_s']:>14.2f} {r['cached_speedup']:>15.2f}x {r['once_steps_per_s']:>21.2f} "
              f"{r['once_speedup']:>8.2f}x {r['peak_rss_MB']:>12.0f}")
    print(f"batch {args.batch}, {args.steps} timed steps after one warm-up; torch threads as the machine sets them")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
