"""The comparison's report: the paper's Fig. 4 (success per task and on average, mean +- standard error over
rollouts, one bar per mixture), Table II (mixture vs success) and the grasp rate (SIMPLER's partial success), Table
III (delta_BGTS vs #episodes vs success) when ego mixtures were re-curated, and what each step reused, as report.md
and PNG in the output folder. Each suite evaluated has its own average."""
from __future__ import annotations

import os

from schemas import from_rows
from tasks.evaluate.report import OVERALL, Summary, bar_chart, suite_summaries

FIGURE = "fig4_success.png"


def _cell(s: Summary) -> str:
    return f"{100 * s.mean:.1f} ± {100 * s.stderr:.1f}"


def _rate(s: Summary) -> str:
    return f"{100 * s.grasp_rate:.1f}"


def summaries(results: list[dict]) -> dict[str, list[Summary]]:
    """Per mixture: each suite's tasks and its average, the suites in order."""
    return {r["mixture"]: [s for suite in suite_summaries(from_rows("eval_results", r["rows"])).values()
                           for s in suite] for r in results}


def first_average(summaries_: list[Summary]) -> Summary:
    """The average of the first suite evaluated (the paper's four tasks when they were)."""
    return next(s for s in summaries_ if s.task.startswith(OVERALL))


def success_table(by_mixture: dict[str, list[Summary]], cell=_cell) -> str:
    """Table II: one row per mixture, success (%) per task and on average (or another `cell` of each summary)."""
    tasks = [s.task for s in next(iter(by_mixture.values()))]
    lines = ["| mixture | " + " | ".join(f"**{t}**" if t.startswith(OVERALL) else t for t in tasks) + " |",
             "|---|" + "---:|" * len(tasks)]
    lines += [f"| {name} | " + " | ".join(cell(s) for s in rows) + " |" for name, rows in by_mixture.items()]
    return "\n".join(lines)


def bgts_table(results: list[dict], by_mixture: dict[str, list[Summary]]) -> str:
    """Table III: the ego mixtures by curation threshold, their episodes and average success."""
    lines = ["| delta_BGTS | mixture | #episodes | success (%) |", "|---:|---|---:|---:|"]
    ego = sorted((r for r in results if r["ego_only"] and r["ego_fraction"] is None),
                 key=lambda r: r["delta_bgts"])
    for r in ego:
        threshold = "/".join(f"{t:g}" for t in r["delta_bgts"])
        lines.append(f"| {threshold} | {r['mixture']} | {r['ego_episodes']} | {_cell(first_average(by_mixture[r['mixture']]))} |")
    return "\n".join(lines)


def steps_table(results: list[dict]) -> str:
    """What each mixture's chain trained, evaluated or reused, with the lineage ids."""
    def step(done: dict | None) -> str:
        return "—" if done is None else f"{'reused' if done['reused'] else 'ran'} {done['id']}"

    lines = ["| mixture | pretrain checkpoint | posttrain checkpoint | evaluation |", "|---|---|---|---|"]
    lines += [f"| {r['mixture']} | {step(r['pretrain'])} | {step(r['posttrain'])} | {step(r['evaluation'])} |"
              for r in results]
    return "\n".join(lines)


def write_report(out: str, run_id: str, settings, results: list[dict]) -> tuple[str, str]:
    """report.md and the figure in `out`; returns (Table II, the report's path)."""
    by_mixture = summaries(results)
    os.makedirs(out, exist_ok=True)
    bar_chart(by_mixture, os.path.join(out, FIGURE))
    table_ii = success_table(by_mixture)
    sections = [
        f"# Mixture comparison {run_id}",
        f"preset `{settings.preset}`, pre-training {settings.pretrain_steps} steps, post-training "
        f"{settings.posttrain_steps} steps on {settings.demos_per_task} demos per task, batch {settings.batch}, "
        f"lr {settings.lr:g}, seed {settings.seed}"
        f"{', vision tower trained' if settings.train_vision else ''}"
        f"{f', images shifted by up to {settings.shift} px' if settings.shift else ''}; "
        f"{settings.rollouts} rollouts per task on "
        f"{', '.join(settings.tasks)}, on layouts none of the demos has (evaluation seed {settings.evaluation_seed}). "
        f"Success: mean score ± standard error over rollouts, in %.",
        f"![Fig. 4]({FIGURE})",
        f"## Table II: mixture vs success\n\n{table_ii}",
        f"## Grasp rate (%): the object grasped at any step (SIMPLER's partial success)\n\n"
        f"{success_table(by_mixture, _rate)}",
    ]
    if any(r["recurated"] for r in results):
        sections.append(f"## Table III: delta_BGTS vs #episodes vs success\n\n{bgts_table(results, by_mixture)}")
    sections.append(f"## Steps\n\n{steps_table(results)}")
    path = os.path.join(out, "report.md")
    with open(path, "w") as f:
        f.write("\n\n".join(sections) + "\n")
    return table_ii, path
