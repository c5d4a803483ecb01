"""Refactors keep the rows: a small synthetic corpus of the four datasets goes through the ingest steps (plan,
extract, curate, normalization statistics; Prefect-free, as the flows wire them), and every lake row is compared
with the committed digest `tests/data/rows_digest.json`, made before the refactors of issue 12.

The digest keeps each row's strings, numbers and bools as they are, and each list of floats as a few numbers
(count, non-finite count, sum, sum of |x|, an index-weighted sum), floats compared with a relative tolerance of
1e-6: a change of code that changes rows fails here, naming the table, the row and the column.

The digest also keeps the SHA-256 of each dataset's corpus files. The rows are a function of those files, but the
files are not quite a function of the seed: MuJoCo's offscreen RGB under Mesa's llvmpipe differs by a few levels at
a few pixels in about one fresh process in six, and more often in later renders of one process (depth, masks and
annotations are exact), and H.264 spreads those pixels over later frames; and a machine of another CPU renders
its own way every time (llvmpipe's JIT code follows the CPU's vector instructions). So the digest keeps rows per
rendering it was written on, and each dataset's corpus is generated in a fresh process of its own, again (up to
CORPUS_TRIES times) until its files are those of a rendering the digest knows; its rows are then compared with
that rendering's. A dataset that renders its own way on this machine (the same unknown files from two of the first
three processes) is not compared, and says so; the test is skipped when no dataset is. The digest is written on the
files that two of up to three fresh processes agree on: the machine's common rendering.

A change meant to change rows rewrites the digest on one machine (and says why in its commit); on a machine that
renders differently, the same code's rows are added beside it:

    .venv/bin/python tests/test_rows_unchanged.py --write
    .venv/bin/python tests/test_rows_unchanged.py --add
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
import warnings
from pathlib import Path

import pytest

DIGEST = Path(__file__).parent / "data" / "rows_digest.json"
# a seed per dataset such that each has extracted trajectories and kept or rejected episodes at 192 px
SEEDS = {"ego4d": 3, "egoexo4d": 4, "hdepic": 6, "nymeria": 7}
# each table's rows sorted by these columns
TABLES = {"clips": ("clip_id",), "rejects": ("dataset", "file", "record", "field", "reason"),
          "trajectories": ("clip_id",), "episodes": ("episode_id",), "norm_stats": ("dataset", "feature")}
RTOL, ATOL = 1e-6, 1e-9
CORPUS_TRIES = 10  # a dataset tried alone takes seconds; some datasets render two ways about equally often
UNKNOWN_AFTER = 3  # tries after which files two of them agree on, which the digest does not know, are this machine's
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


def made_corpus(corpus: Path, known: dict[str, set[str]] | None, votes: int = 1) -> list[dict]:
    """Each dataset's corpus generated under `corpus` in a fresh process of its own, tried again (in another) while
    its files are none of the `known` ones (dataset -> SHA-256s), up to CORPUS_TRIES times, or until UNKNOWN_AFTER
    tries of which two made the same unknown files (this machine's rendering); without `known`, the files that
    `votes` of up to 2 * votes - 1 tries agree on (the common rendering, not a rare one)."""
    made = []
    for dataset in SEEDS:
        want = None if known is None else known.get(dataset, set())
        seen: dict[str, int] = {}
        for tries in range(1, (CORPUS_TRIES if want is not None else 2 * votes - 1) + 1):
            done = _fresh("--generate", dataset, str(corpus))
            if done.returncode != 0:
                raise AssertionError(f"generating {dataset} failed (exit {done.returncode}):\n{done.stderr[-3000:]}")
            sha = json.loads(done.stdout.strip().splitlines()[-1])["sha256"]
            seen[sha] = seen.get(sha, 0) + 1
            if want is None and seen[sha] >= votes:
                break
            if want is not None and (sha in want or (tries >= UNKNOWN_AFTER and max(seen.values()) >= 2)):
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


def made_digest(out: Path, build: Path, known: dict[str, set[str]] | None, votes: int = 1) -> dict:
    """The digest of rows built by a fresh Python process under `build`, on the corpus `made_corpus` generates
    there."""
    shutil.rmtree(build, ignore_errors=True)
    made_corpus(build / "corpus", known, votes)
    done = _fresh("--out", str(out), str(build))
    if done.returncode != 0:
        raise AssertionError(f"the build failed (exit {done.returncode}):\n{done.stderr[-3000:]}")
    return json.loads(out.read_text())


def of_dataset(digest_rows: dict, dataset: str) -> dict:
    return {table: [r for r in rows if r["dataset"] == dataset] for table, rows in digest_rows.items()}


def renderings(digest_file: dict) -> dict[str, dict[str, dict]]:
    """dataset -> the SHA-256 of its files -> its rows in the rendering of those files."""
    known: dict[str, dict[str, dict]] = {}
    for rendering in digest_file["renderings"]:
        for dataset in SEEDS:
            rows = of_dataset(rendering, dataset)
            known.setdefault(dataset, {})[rows["corpus"][0]["sha256"]] = {t: rows[t] for t in TABLES}
    return known


def _write(digest_file: dict, path: Path) -> None:
    """One row per line, so that a rewrite's diff shows the rows it changed."""
    def rendering(made: dict) -> str:
        return "{\n" + ",\n".join(f"{json.dumps(t)}: [\n" + ",\n".join(json.dumps(r, sort_keys=True) for r in rows)
                                  + "\n]" for t, rows in made.items()) + "\n}"
    path.write_text('{"renderings": [\n' + ",\n".join(rendering(m) for m in digest_file["renderings"]) + "\n]}\n")


def test_the_ingest_steps_give_the_rows_of_the_digest(tmp_path):
    known = renderings(json.loads(DIGEST.read_text()))
    made = made_digest(tmp_path / "digest.json", tmp_path / "build", {d: set(r) for d, r in known.items()})
    assert set(SEEDS) == {r["dataset"] for r in made["trajectories"] if r["status"] == "ok"}
    found, unknown = [], []
    for dataset in SEEDS:
        rows = of_dataset(made, dataset)
        expected = known[dataset].get(rows["corpus"][0]["sha256"])
        if expected is None:
            unknown.append(dataset)
        else:
            found += differences(expected, {t: rows[t] for t in TABLES}, dataset)
    assert not found, f"{len(found)} differences from {DIGEST.name}, e.g.:\n" + "\n".join(found[:20])
    if unknown:
        message = (f"{', '.join(unknown)}: this machine renders {'its' if len(unknown) == 1 else 'their'} corpus "
                   f"in a way {DIGEST.name} does not know, so their rows were not compared; on this code's commit, "
                   f"`python {Path(__file__).name} --add` adds this rendering")
        if len(unknown) == len(SEEDS):
            pytest.skip(message)
        warnings.warn(message)


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    if sys.argv[1:2] == ["--generate"] and len(sys.argv) == 4:  # one dataset's corpus, in its own process
        print(json.dumps(generate_dataset(Path(sys.argv[3]), sys.argv[2])))
    elif sys.argv[1:2] == ["--out"] and len(sys.argv) == 4:  # the rows of the generated corpus, in its own process
        made = json.loads(json.dumps(digest(build_rows(Path(sys.argv[3])))))
        Path(sys.argv[2]).write_text(json.dumps(made))
    elif sys.argv[1:] in (["--write"], ["--add"]):  # rows of the files 2 of up to 3 fresh processes per dataset make
        with tempfile.TemporaryDirectory() as tmp:
            made = made_digest(Path(tmp) / "digest.json", Path(tmp) / "build", None, votes=2)
        kept = json.loads(DIGEST.read_text())["renderings"] if sys.argv[1] == "--add" else []
        kept = [r for r in kept if r["corpus"] != made["corpus"]] + [made]
        DIGEST.parent.mkdir(exist_ok=True)
        _write({"renderings": kept}, DIGEST)
        print(f"wrote {DIGEST}: {len(kept)} rendering(s); this one: "
              + ", ".join(f"{t} {len(r)} rows" for t, r in made.items()))
    else:
        sys.exit(__doc__)
