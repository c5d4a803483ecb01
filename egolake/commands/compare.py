"""`egolake compare`: the paper's mixture comparison through the Prefect `compare` flow: per mixture pre-train,
post-train on the sim demos and evaluate, every step reused when its inputs are unchanged; prints Table II and
writes the report (docs/experiments.md)."""
from __future__ import annotations

from egolake.cli import add_lake_option


def _floats(text: str) -> list[float]:
    return [float(x) for x in text.split(",") if x.strip()]


def register(sub) -> None:
    p = sub.add_parser("compare", help="compare pre-training mixtures: pretrain, posttrain and evaluate each")
    add_lake_option(p)
    p.add_argument("--mixtures", default="scratch,ego,bridge,ego+bridge",
                   help="comma-separated: scratch (no pre-training), ego (the lake's kept episodes), bridge (the "
                        "Bridge-format set), ego+bridge (0.5/0.5), or a mixture of `egolake merge` (default "
                        "%(default)s)")
    p.add_argument("--bgts", type=_floats, default=[], metavar="X,Y",
                   help="also ego mixtures re-curated at these delta_BGTS (in memory: the lake keeps its episodes)")
    p.add_argument("--ego-fractions", type=_floats, default=[], metavar="F,G",
                   help="also ego mixtures of these fractions of the export's episodes per dataset")
    p.add_argument("--preset", default="small", help="tiny | small (default %(default)s)")
    p.add_argument("--pretrain-steps", type=int, default=1000)
    p.add_argument("--posttrain-steps", type=int, default=1000)
    p.add_argument("--demos-per-task", type=int, default=25, help="sim demos per task for post-training (paper: 25)")
    p.add_argument("--rollouts", type=int, default=50, help="evaluation rollouts per task (default %(default)s)")
    p.add_argument("--suite", choices=["aloha", "simpler", "all"], default="aloha",
                   help="evaluation suite: the paper's four tasks, SIMPLER's four BridgeData V2 tasks, or both "
                        "(docs/evaluation.md); post-training uses the demos of the same tasks (default %(default)s)")
    p.add_argument("--tasks", default="all", help="'all' of the suite or comma-separated tasks, e.g. carrot-pot")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--batch", type=int, default=8, help="global batch per optimizer step (default %(default)s)")
    p.add_argument("--lr", type=float, default=5e-5, help="peak learning rate (paper: 5e-5)")
    p.add_argument("--lr-schedule", default="constant", choices=("constant", "cosine"),
                   help="every training run's: constant (the paper's), or cosine decay to 0 after the warm-up")
    p.add_argument("--warmup-steps", type=int, default=0, help="linear warm-up steps of every training run")
    p.add_argument("--train-vision", action="store_true",
                   help="also train the VLM's vision tower (the random-initialized VLMs of tiny and small)")
    p.add_argument("--shift", type=int, default=0, metavar="PX", help="image augmentation: random translation")
    p.add_argument("--vlm", metavar="PATH", help="the frozen VLM of every new expert: a folder of `egolake "
                                                 "vlm-pretrain` (default: the preset's, randomly initialized)")
    p.add_argument("--workers", type=int, default=1, help="DataLoader workers and rollout processes (0: in process)")
    p.add_argument("--bridge", metavar="PATH", help="a downloaded Bridge port (LeRobot v2.0/v2.1/v3.0) instead of "
                                                    "the embedded Bridge-format set")
    p.add_argument("--bridge-per-task", type=int, default=25,
                   help="episodes per task of the embedded Bridge-format set, generated once (default %(default)s)")
    p.add_argument("--out", required=True, help="folder for the report, the runs, the exports and the cached demos")
    p.set_defaults(func=run)


def run(args) -> int:
    from pathlib import Path

    from egolake.errors import EgolakeError
    from egolake.lake import Lake
    from flows.compare import compare
    from tasks.compare.stage import Settings, vlm_identity
    from tasks.evaluate.task import resolve_suite, resolve_tasks

    counts = (args.pretrain_steps, args.posttrain_steps, args.demos_per_task, args.rollouts, args.batch,
              args.bridge_per_task)
    if min(counts) < 1 or args.workers < 0:
        raise EgolakeError("--pretrain-steps, --posttrain-steps, --demos-per-task, --rollouts, --batch and "
                           "--bridge-per-task must be at least 1, --workers at least 0")
    tasks = resolve_tasks(args.tasks, resolve_suite(args.suite))
    settings = Settings(preset=args.preset, pretrain_steps=args.pretrain_steps, posttrain_steps=args.posttrain_steps,
                        demos_per_task=args.demos_per_task, rollouts=args.rollouts, seed=args.seed,
                        tasks=tuple(t.name for t in tasks), batch=args.batch, lr=args.lr,
                        lr_schedule=args.lr_schedule, warmup_steps=args.warmup_steps,
                        workers=args.workers, bridge_per_task=args.bridge_per_task,
                        train_vision=args.train_vision, shift=args.shift,
                        vlm=str(Path(args.vlm).resolve()) if args.vlm else None,
                        vlm_id=vlm_identity(args.vlm) if args.vlm else None)
    # absolute: the paths go into mixture records, run settings and policy names that later runs compare
    state = compare(lake=Lake(args.lake).url, mixtures=[m.strip() for m in args.mixtures.split(",") if m.strip()],
                    out=str(Path(args.out).resolve()), settings=settings, bgts=args.bgts,
                    ego_fractions=args.ego_fractions, bridge=str(Path(args.bridge).resolve()) if args.bridge else None,
                    return_state=True)
    result = state.result()  # a failed run raises its error here: the CLI prints it
    print(result["table"])
    print(f"\nrun {result['run_id']}: report {result['report']}")
    return 0
