"""The floors of the house (README, "Code layout"): each imports only from the floors below it, at module level or
inside functions alike, so that algorithms stay testable without Prefect and the lake never depends on a stage."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
CORE = ("egolake/lake.py", "egolake/catalog.py", "egolake/ids.py", "egolake/errors.py", "egolake/output.py")
ENTRY = ("egolake.cli", "egolake.commands")

# floor -> module prefixes it must never import
FORBIDDEN = {
    "schemas": ("egolake.lake", "egolake.catalog", "egolake.output", "tasks", "flows", "prefect", *ENTRY),
    "core": ("tasks", "flows", "prefect", *ENTRY),
    "tasks": ("flows", "prefect", *ENTRY),
    "flows": ENTRY,
}


def floor_files(floor: str) -> list[Path]:
    if floor == "core":
        return [REPO / f for f in CORE]
    return sorted((REPO / floor).rglob("*.py"))


def imported_modules(path: Path) -> set[str]:
    modules = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            modules.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            modules.add(node.module)
            modules.update(f"{node.module}.{alias.name}" for alias in node.names)  # from egolake import cli
    return modules


def _within(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


@pytest.mark.parametrize("floor", list(FORBIDDEN))
def test_floor_imports_only_from_below(floor):
    files = floor_files(floor)
    assert files, f"no files found for {floor}"
    violations = [f"{path.relative_to(REPO)} imports {module}"
                  for path in files for module in sorted(imported_modules(path))
                  if any(_within(module, prefix) for prefix in FORBIDDEN[floor])]
    assert not violations, "\n".join(violations)


# the pieces several stages share, and what each must not import sideways: a stage's package
STAGES = tuple(f"tasks.{s}" for s in ("extract", "ingest", "curate", "export", "evaluate", "synth", "merge", "policy",
                                      "compare"))
SHARED = {
    "tasks/camera": STAGES,  # pinhole intrinsics and projection, Fisheye624, undistortion, COLMAP intrinsics
    "tasks/video": STAGES,  # clip-window decoding, MP4 writing
    "tasks/geometry.py": STAGES,  # rigid transforms, quaternions
    "tasks/errors.py": STAGES,  # the extraction errors
    "tasks/export": ("tasks.ingest", "tasks.evaluate", "tasks.extract"),
}


@pytest.mark.parametrize("shared", list(SHARED))
def test_shared_pieces_do_not_import_the_stages_sideways(shared):
    path = REPO / shared
    files = sorted(path.rglob("*.py")) if path.is_dir() else [path]
    assert files, f"no files found for {shared}"
    violations = [f"{f.relative_to(REPO)} imports {module}" for f in files for module in sorted(imported_modules(f))
                  if any(_within(module, prefix) for prefix in SHARED[shared])]
    assert not violations, "\n".join(violations)


def test_the_scan_sees_function_level_imports(tmp_path):
    sample = tmp_path / "sample.py"
    sample.write_text("def f():\n    from prefect import flow\n    import flows.ingest\n")
    assert {"prefect", "prefect.flow", "flows.ingest"} <= imported_modules(sample)
