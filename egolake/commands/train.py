"""`egolake pretrain` and `egolake posttrain`: train the pi0 policy through the Prefect flows of the same names;
the run, its loss curve and every checkpoint are recorded in the lake (train_runs, train_metrics, checkpoints)."""
from __future__ import annotations

from pathlib import Path

from egolake.cli import add_lake_option


def _add_training_options(p, *, pretrain: bool) -> None:
    from tasks.policy.mapping import shipped_mappings

    add_lake_option(p)
    p.add_argument("--data", action="append", required=True, metavar="ROOT[:WEIGHT][@MAPPING]",
                   help="a LeRobot dataset root (codebase v2.0, v2.1 or v3.0), optionally with a sampling weight and "
                        f"a feature mapping: a shipped name ({', '.join(shipped_mappings())}) or a .yaml path; "
                        "without one, all cameras and all state/action columns. An existing path given whole is "
                        "always a root. "
                        "Repeatable, e.g. --data ego:0.5@egolake_ego --data bridge:0.5@bridge_orig_lerobot. "
                        "Or, alone, mixture:NAME (a mixture of `egolake merge` in --lake) or mixture:FILE.json (its "
                        "manifest file): its sources, weights, mappings and normalization stats")
    p.add_argument("--out", required=True, help="run folder for checkpoints (step-XXXXXX/) and loss.png")
    if pretrain:
        p.add_argument("--preset", default="small", help="tiny | small | paper (default %(default)s)")
    else:
        p.add_argument("--init", help="checkpoint folder to start from; omit to post-train a fresh expert (scratch)")
        p.add_argument("--preset", default="small", help="with no --init: the preset of the fresh expert")
    p.add_argument("--vlm", help="a new expert's frozen VLM: a local folder of a saved PaliGemma (the paper preset's "
                                 "weights and tokenizer, or `egolake vlm-pretrain`'s); default: the preset's, randomly "
                                 "initialized")
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--batch", type=int, default=8, help="global batch per optimizer step (default %(default)s)")
    p.add_argument("--grad-accum", type=int, default=1)
    p.add_argument("--lr", type=float, default=5e-5, help="peak learning rate (paper: 5e-5)")
    p.add_argument("--lr-schedule", default="constant", choices=("constant", "cosine"),
                   help="constant (the paper's), or cosine: warm-up, then a cosine decay to 0 at --steps")
    p.add_argument("--warmup-steps", type=int, default=0, help="linear warm-up steps (default: none)")
    p.add_argument("--weight-decay", type=float, default=1e-10)
    p.add_argument("--clip", type=float, default=1.0, help="gradient norm clip")
    p.add_argument("--chunk", type=int, help="action horizon H (default: the preset's)")
    p.add_argument("--train-vision", action="store_true",
                   help="a new expert: also train the VLM's vision tower (the LM stays frozen); for random-initialized "
                        "VLMs, whose frozen image features hardly locate objects (docs/policy.md)")
    p.add_argument("--shift", type=int, default=0, metavar="PX",
                   help="image augmentation: translate each camera image by up to PX pixels (default: none)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--save-every", type=int, default=0, help="checkpoint every N steps (default: only the last)")
    p.add_argument("--workers", type=int, default=1, help="DataLoader workers per process")
    p.add_argument("--nproc", type=int, default=1, help="data-parallel processes (torchrun; gloo on CPU, NCCL on GPU)")
    p.add_argument("--device", default="auto", help="auto | cpu | cuda")
    p.add_argument("--resume", action="store_true", help="continue the latest checkpoint in --out exactly")


def register(sub) -> None:
    p = sub.add_parser("pretrain", help="pre-train the pi0 policy (frozen VLM) on LeRobot datasets")
    _add_training_options(p, pretrain=True)
    p.set_defaults(func=run, flow_name="pretrain")
    p = sub.add_parser("posttrain", help="post-train a checkpoint (or a fresh expert) on task demonstrations")
    _add_training_options(p, pretrain=False)
    p.set_defaults(func=run, flow_name="posttrain")


MIXTURE = "mixture:"


def resolve_mixture(args) -> str | None:
    """--data mixture:NAME -> the manifest of the lake's committed mixture NAME, written into the run folder (so the
    trainer reads a file and never the lake); mixture:FILE.json -> that file."""
    from egolake.errors import EgolakeError
    from egolake.lake import Lake
    from tasks.merge import stage

    mixtures = [spec[len(MIXTURE):] for spec in args.data if spec.startswith(MIXTURE)]
    if not mixtures:
        return None
    if len(args.data) > 1:
        raise EgolakeError("--data mixture:NAME is the whole training data: give it alone")
    if mixtures[0].endswith(".json"):
        return str(Path(mixtures[0]).resolve())
    return str(stage.write_manifest(stage.resolve_mixture(Lake(args.lake, create=False), mixtures[0]),
                                    Path(args.out) / "mixture.json"))


def training_config(args):
    from tasks.policy.train import TrainConfig

    mixture = resolve_mixture(args)
    return TrainConfig(data=[] if mixture else args.data, mixture=mixture, out=args.out, preset=args.preset,
                       init=getattr(args, "init", None),
                       vlm=getattr(args, "vlm", None), steps=args.steps, batch=args.batch, grad_accum=args.grad_accum,
                       lr=args.lr, lr_schedule=args.lr_schedule, warmup_steps=args.warmup_steps,
                       weight_decay=args.weight_decay, clip=args.clip, seed=args.seed,
                       save_every=args.save_every, workers=args.workers, device=args.device, chunk=args.chunk,
                       train_vision=args.train_vision, shift=args.shift, resume=args.resume)


def run(args) -> int:
    from egolake.errors import EgolakeError
    from egolake.lake import Lake

    if args.steps < 1 or args.batch < 1 or args.nproc < 1:
        raise EgolakeError("--steps, --batch and --nproc must be at least 1")
    if args.flow_name == "pretrain":
        from flows.pretrain import pretrain as flow
    else:
        from flows.posttrain import posttrain as flow
    state = flow(lake=Lake(args.lake).url, config=training_config(args), nproc=args.nproc, return_state=True)
    if not state.is_completed():
        print(f"error: {state.message}")
        return 1
    r = state.result()
    print(f"run {r['run_id']}: {r['steps']} steps, loss {r['first_loss']:.4f} -> {r['final_loss']:.4f}; "
          f"checkpoint {r['checkpoint']} (id {r['checkpoint_id']}); loss curve {r['loss_curve']}")
    return 0
