"""Refactors keep the rows: a small synthetic corpus of the four datasets goes through the ingest steps (plan,
extract, curate, normalization statistics; Prefect-free, as the flows wire them), and every lake row is compared
with the committed digest `tests/data/rows_digest.json`, made before the refactors of issue 12.

The digest keeps each row's strings, numbers and bools as they are, and each list of floats as a few numbers
(count, non-finite count, sum, sum of |x|, an index-weighted sum), floats compared with a relative tolerance of
1e-6: a change of code that changes rows fails here, naming the table, the row and the column.

The digest also keeps the SHA-256 of each dataset's corpus files. The rows are a function of those files, but the
files are not quite a function of the seed: MuJoCo's offscreen RGB under Mesa's llvmpipe differs by a few levels at
a few pixels in about one fresh process in six, and more often in later renders of one process (depth, masks and
annotations are exact), and H.264 spreads those pixels over later frames. So each dataset's corpus is generated in
a fresh process of its own, again (up to CORPUS_TRIES times) until its files are those the digest was made on; a
dataset whose files never are still passes when its rows are the digest's (some renderings do not reach the rows),
and fails saying so when they are not (a change of the generator: rewrite the digest). The digest is written on the
files that two of up to three fresh processes agree on: the common rendering.

A change meant to change rows rewrites the digest (and says why in its commit):

    .venv/bin/python tests/test_rows_unchanged.py --write
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

DIGEST = Path(__file__).parent / "data" / "rows_digest.json"
# a seed per dataset such that each has extracted trajectories and kept or rejected episodes at 192 px
SEEDS = {"ego4d": 3, "egoexo4d": 4, "hdepic": 6, "nymeria": 7}
# each table's rows sorted by these columns
TABLES = {"clips": ("clip_id",), "rejects": ("dataset", "file", "record", "field", "reason"),
          "trajectories": ("clip_id",), "episodes": ("episode_id",), "norm_stats": ("dataset", "feature")}
RTOL, ATOL = 1e-6, 1e-9
CORPUS_TRIES = 10  # a dataset tried alone takes seconds; some datasets render two ways about equally often
# the Ego4D video's intrinsics are pinned to those the digest was made with, so that the digest follows the
# extraction only (COLMAP has its own test, test_colmap_intrinsics.py): COLMAP's raw estimate of then, used as it
# was read before the half-pixel correction (the centred principal point of egolake's convention is 95.5, 71.5)
PINNED_INTRINSICS = {"51006a05-ddf8-461e-8e83-32f442748c05": (117.32259879706722, 96.0, 72.0)}


def pinned_intrinsics(video):
    from tasks.camera.pinhole import Intrinsics

    f, cx, cy = PINNED_INTRINSICS[video.video_id]
    return Intrinsics(f, f, cx, cy)


def dataset_files(corpus: Path, dataset: str) -> dict:
    """One SHA-256 over a dataset's files (relative paths and bytes), in the digest's row form."""
    h = hashlib.sha256()
    for path in sorted(p for p in (corpus / dataset).rglob("*") if p.is_file()):
        h.update(str(path.relative_to(corpus)).encode() + b"\0" + hashlib.sha256(path.read_bytes()).digest())
    return {"dataset": dataset, "sha256": h.hexdigest()}


def generate_dataset(corpus: Path, dataset: str) -> dict:
    """The digest's corpus of one dataset under `corpus`, and its files."""
    from tasks.synth import FailureRates, generate

    # readable failures at their default rates; file-level ones (which fail a whole unit) off
    rates = FailureRates(malformed_annotation=0.0, corrupt_video=0.0)
    generate(dataset, corpus, clips=2, seed=SEEDS[dataset], rates=rates, actions_per_video=2, pinhole_size=(192, 144),
             fisheye_size=192, trajectory_hz=100.0, nymeria_15fps_fraction=1.0, progress=False)
    return dataset_files(corpus, dataset)


def _fresh(*arguments: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    return subprocess.run([sys.executable, __file__, *arguments], env=env, timeout=900, capture_output=True, text=True)


def made_corpus(corpus: Path, expected: list[dict] | None, votes: int = 1) -> list[dict]:
    """Each dataset's corpus generated under `corpus` in a fresh process of its own, tried again (in another) while
    its files are not the `expected` ones (after CORPUS_TRIES the last files stay: their rows may still be the
    digest's); without `expected`, the files that `votes` of up to 2 * votes - 1 tries agree on (the common
    rendering, not a rare one)."""
    made = []
    for dataset in SEEDS:
        want = None if expected is None else next(e["sha256"] for e in expected if e["dataset"] == dataset)
        seen: dict[str, int] = {}
        for _ in range(CORPUS_TRIES if want else 2 * votes - 1):
            done = _fresh("--generate", dataset, str(corpus))
            if done.returncode != 0:
                raise AssertionError(f"generating {dataset} failed (exit {done.returncode}):\n{done.stderr[-3000:]}")
            sha = json.loads(done.stdout.strip().splitlines()[-1])["sha256"]
            seen[sha] = seen.get(sha, 0) + 1
            if sha == want or (want is None and seen[sha] >= votes):
                break
        else:
            if want is None:
                raise AssertionError(f"no two of {sum(seen.values())} fresh processes made the same {dataset} files")
        made.append({"dataset": dataset, "sha256": sha})  # the files the last try left
    return made


def build_rows(out: Path) -> dict[str, list[dict]]:
    """The lake rows of the digest's corpus generated under `out`/corpus (two actions of one video per dataset), and
    the corpus's files as `corpus`."""
    from egolake.lake import Lake
    from tasks.curate.episodes import CurationParams
    from tasks.curate.stage import curate_shard, publish_normalization
    from tasks.ingest.stage import plan_dataset
    from tasks.ingest.unit import IngestConfig, extract_unit

    corpus, lake = out / "corpus", Lake(str(out / "lake"))
    files = [dataset_files(corpus, dataset) for dataset in SEEDS]
    for dataset in SEEDS:
        plan = plan_dataset(lake, dataset, corpus / dataset, 1, "digest")
        for unit in plan.units:
            extract_unit(lake, unit, plan.clips, plan.videos, IngestConfig(), "digest",
                         estimate_intrinsics=pinned_intrinsics)
        curate_shard(lake, dataset, 0, CurationParams(), "digest")
        publish_normalization(lake, dataset, "digest")
    root = str(out)
    rows = {table: sorted(([_without_root(r, root) for r in lake.read_table(table).to_pylist()]),
                          key=lambda r: tuple(str(r[k]) for k in keys))
            for table, keys in TABLES.items()}
    return {"corpus": files, **rows}


def _without_root(value, root: str):
    """Paths spelt relative to the build folder (a temporary folder)."""
    if isinstance(value, str):
        return value.replace(root, "<root>")
    if isinstance(value, dict):
        return {k: _without_root(v, root) for k, v in value.items()}
    if isinstance(value, list):
        return [_without_root(v, root) for v in value]
    return value


def _floats(value) -> list[float] | None:
    """The floats of a float or a (nested) list of floats, flattened; None for anything else."""
    if isinstance(value, float):
        return [value]
    if isinstance(value, list) and value:
        flat = []
        for item in value:
            inner = _floats(item) if isinstance(item, (float, list)) else None
            if inner is None:
                return None
            flat += inner
        return flat
    return None


def summary(value):
    """A row value as the digest keeps it: a list of floats as [count, non-finite, sum, sum of |x|, ramp]."""
    if isinstance(value, dict):
        return {k: summary(v) for k, v in sorted(value.items())}
    if isinstance(value, list) and value and isinstance(value[0], tuple):  # a map column: (key, value) pairs
        return {str(k): summary(v) for k, v in sorted(value)}
    floats = _floats(value) if isinstance(value, list) else None
    if floats is None:
        return value
    finite = [x for x in floats if math.isfinite(x)]
    n = len(finite) or 1
    return [len(floats), len(floats) - len(finite), math.fsum(finite), math.fsum(abs(x) for x in finite),
            math.fsum(x * (i + 1) / n for i, x in enumerate(finite))]


def digest(rows: dict[str, list[dict]]) -> dict:
    return {table: table_rows if table == "corpus" else [summary(r) for r in table_rows]
            for table, table_rows in rows.items()}


def differences(expected, actual, where: str = "") -> list[str]:
    """Where two digests disagree (floats compared within RTOL/ATOL)."""
    if isinstance(expected, dict) and isinstance(actual, dict):
        if expected.keys() != actual.keys():
            return [f"{where}: keys {sorted(expected)} != {sorted(actual)}"]
        return [d for k in expected for d in differences(expected[k], actual[k], f"{where}.{k}")]
    if isinstance(expected, list) and isinstance(actual, list) and len(expected) == len(actual):
        return [d for i, (e, a) in enumerate(zip(expected, actual)) for d in differences(e, a, f"{where}[{i}]")]
    if isinstance(expected, float) and isinstance(actual, (float, int)):
        return [] if math.isclose(expected, actual, rel_tol=RTOL, abs_tol=ATOL) else [f"{where}: {expected} != {actual}"]
    return [] if expected == actual else [f"{where}: {expected!r} != {actual!r}"]


def made_digest(out: Path, build: Path, expected_corpus: list[dict] | None, votes: int = 1) -> dict:
    """The digest of rows built by a fresh Python process under `build`, on the corpus `made_corpus` generates
    there."""
    shutil.rmtree(build, ignore_errors=True)
    made_corpus(build / "corpus", expected_corpus, votes)
    done = _fresh("--out", str(out), str(build))
    if done.returncode != 0:
        raise AssertionError(f"the build failed (exit {done.returncode}):\n{done.stderr[-3000:]}")
    return json.loads(out.read_text())


def _write(made: dict, path: Path) -> None:
    path.write_text("{\n" + ",\n".join(f"{json.dumps(t)}: [\n" + ",\n".join(json.dumps(r, sort_keys=True) for r in rows)
                                        + "\n]" for t, rows in made.items()) + "\n}\n")


def of_dataset(digest_rows: dict, dataset: str) -> dict:
    return {table: [r for r in rows if r["dataset"] == dataset] for table, rows in digest_rows.items()}


def test_the_ingest_steps_give_the_rows_of_the_digest(tmp_path):
    expected = json.loads(DIGEST.read_text())
    made = made_digest(tmp_path / "digest.json", tmp_path / "build", expected["corpus"])
    assert set(SEEDS) == {r["dataset"] for r in made["trajectories"] if r["status"] == "ok"}
    found = []
    for dataset in SEEDS:
        (files,) = of_dataset(made, dataset)["corpus"]
        other = files != of_dataset(expected, dataset)["corpus"][0]
        rows = differences({t: of_dataset(expected, dataset)[t] for t in TABLES},
                           {t: of_dataset(made, dataset)[t] for t in TABLES}, dataset)
        if rows and other:  # a rendering the digest was not made on, CORPUS_TRIES times: say so with the rows
            rows.insert(0, f"{dataset}: its files were not the digest's in {CORPUS_TRIES} fresh processes (a change "
                           f"of the generator: rewrite the digest with --write)")
        found += rows  # other files with the digest's rows: that rendering does not reach this dataset's rows
    assert not found, f"{len(found)} differences from {DIGEST.name}, e.g.:\n" + "\n".join(found[:20])


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    if sys.argv[1:2] == ["--generate"] and len(sys.argv) == 4:  # one dataset's corpus, in its own process
        print(json.dumps(generate_dataset(Path(sys.argv[3]), sys.argv[2])))
    elif sys.argv[1:2] == ["--out"] and len(sys.argv) == 4:  # the rows of the generated corpus, in its own process
        _write(json.loads(json.dumps(digest(build_rows(Path(sys.argv[3]))))), Path(sys.argv[2]))
    elif sys.argv[1:] == ["--write"]:  # rows of the corpus that 2 of up to 3 fresh processes per dataset agree on
        with tempfile.TemporaryDirectory() as tmp:
            made = made_digest(Path(tmp) / "digest.json", Path(tmp) / "build", None, votes=2)
        DIGEST.parent.mkdir(exist_ok=True)
        _write(made, DIGEST)
        print(f"wrote {DIGEST}: " + ", ".join(f"{t} {len(r)} rows" for t, r in made.items()))
    else:
        sys.exit(__doc__)
