"""`egolake vlm-pretrain`: the sim-pretrained VLM of a preset (tasks/vlm/pretrain.py), a local folder for
`--vlm PATH` of pretrain, posttrain and compare."""
from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("vlm-pretrain", help="pre-train a preset's vision tower on labelled renders of the evaluation "
                                            "scenes; the saved VLM is then used frozen (--vlm PATH)")
    p.add_argument("--out", required=True, help="folder for the saved VLM (must not exist)")
    p.add_argument("--preset", default="small", help="tiny | small (default %(default)s)")
    p.add_argument("--suite", choices=["aloha", "simpler", "all"], default="all",
                   help="whose scenes are rendered (default %(default)s)")
    p.add_argument("--episodes-per-task", type=int, default=10,
                   help="scripted-expert episodes rendered per task, a view every 2 steps (default %(default)s)")
    p.add_argument("--views-per-episode", type=int, default=0,
                   help="0: a view every 2 steps of each episode; k: k views at random steps, the episode cut short "
                        "after them (thousands of layouts for the cost of a few hundred episodes; default "
                        "%(default)s)")
    p.add_argument("--free-arm-share", type=float, default=0.0,
                   help="with --views-per-episode k: the share of layouts seen instead k times at their start with the "
                        "arm at random poses over the table, so that the VLM cannot find the food by finding the "
                        "gripper that the expert keeps over it (default %(default)s)")
    p.add_argument("--image-size", type=int, default=0,
                   help="the tower's input size in pixels (default: the preset's); policies that load the VLM use it")
    p.add_argument("--patch-size", type=int, default=0, help="the tower's patch size (default: the preset's)")
    p.add_argument("--stem", choices=["patch", "conv"], default=None,
                   help="how pixels become patch tokens: SigLIP's linear embedding of each patch, or stride-2 "
                        "convolutions down to the patch grid, which keep a small object's pixels (default: the "
                        "preset's)")
    p.add_argument("--locate", action="store_true",
                   help="also train a spatial-softmax read-out of every object's position in each image from the "
                        "tower's tokens (the seeing head weighs a class by its pixels, which leaves a 5-pixel food "
                        "unplaced; docs/policy.md)")
    p.add_argument("--tower-steps", type=int, default=0,
                   help="steps that train the tower alone (seeing and locating heads, the LM left out: about 0.75 s "
                        "against 1.3 s a step of all heads, conv stem, batch 64, 2 threads) before --steps of all "
                        "heads (default %(default)s)")
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--batch", type=int, default=64, help="views per optimizer step (default %(default)s)")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=run)


def run(args) -> int:
    from rich.progress import Progress

    from egolake.errors import EgolakeError
    from tasks.vlm.pretrain import VisionPretrainConfig, pretrain_vision

    if min(args.episodes_per_task, args.steps, args.batch) < 1:
        raise EgolakeError("--episodes-per-task, --steps and --batch must be at least 1")
    if min(args.views_per_episode, args.image_size, args.patch_size, args.tower_steps) < 0:
        raise EgolakeError("--views-per-episode, --image-size, --patch-size and --tower-steps must be 0 (the "
                           "default) or more")
    if not 0 <= args.free_arm_share <= 1 or (args.free_arm_share and not args.views_per_episode):
        raise EgolakeError(f"--free-arm-share {args.free_arm_share:g}: give a share in [0, 1], with "
                           "--views-per-episode 1 or more")
    cfg = VisionPretrainConfig(preset=args.preset, suite=args.suite, episodes_per_task=args.episodes_per_task,
                               views_per_episode=args.views_per_episode, free_arm_share=args.free_arm_share,
                               image_size=args.image_size, patch_size=args.patch_size, stem=args.stem,
                               locate=args.locate, tower_steps=args.tower_steps, steps=args.steps, batch=args.batch,
                               lr=args.lr, seed=args.seed)
    with Progress() as progress:
        bars: dict[str, int] = {}

        def on_progress(phase: str, done: int, total: int) -> None:
            if phase not in bars:
                bars[phase] = progress.add_task(phase, total=total)
            progress.update(bars[phase], completed=done)

        result = pretrain_vision(cfg, args.out, on_progress)
    (_, first, _, first_grounding, first_locating), (_, last, _, last_grounding, last_locating) = (
        result.val_loss[0], result.val_loss[-1])
    print(f"{result.views} moments (both cameras) of {result.episodes} episodes rendered in {result.render_s:.0f} s; "
          f"trained {cfg.tower_steps + cfg.steps} steps in {result.train_s:.0f} s. Held out: class loss "
          f"{first:.3f} -> {last:.3f} "
          f"(floor {result.label_entropy:.3f}), object patches classified right {result.object_accuracy:.1%}, pixel "
          f"positions within {result.position_rms:.3f} (RMS, image half-widths), grounding loss "
          f"{first_grounding:.3f} -> {last_grounding:.3f}"
          + (f", locating loss {first_locating:.4f} -> {last_locating:.4f}" if cfg.locate else ""))
    print(f"saved {result.out}: use it with --vlm {result.out}")
    return 0
