"""The paper's four language-conditioned pick-and-place tasks ("Manipulation Task Details")."""
from __future__ import annotations

from dataclasses import dataclass

from egolake.errors import EgolakeError


@dataclass(frozen=True)
class Task:
    food: str
    container: str

    @property
    def name(self) -> str:
        return f"{self.food}-{self.container}"

    @property
    def instruction(self) -> str:
        return f"Pick up the {self.food} and place it into the {self.container}"


TASKS: tuple[Task, ...] = (Task("carrot", "pot"), Task("carrot", "bowl"), Task("onion", "pot"), Task("onion", "bowl"))
TASKS_BY_NAME = {t.name: t for t in TASKS}


def resolve_tasks(spec: str) -> list[Task]:
    """'all' or a comma-separated list of task names such as 'carrot-pot,onion-bowl'."""
    if spec.strip() == "all":
        return list(TASKS)
    names = [s.strip() for s in spec.split(",") if s.strip()]
    unknown = [n for n in names if n not in TASKS_BY_NAME]
    if unknown or not names:
        raise EgolakeError(f"unknown task(s) {unknown or spec!r}; choose 'all' or from {', '.join(TASKS_BY_NAME)}")
    return [TASKS_BY_NAME[n] for n in names]
