"""Refactors keep the rows: a small synthetic corpus of the four datasets goes through the ingest steps (plan,
extract, curate, normalization statistics; Prefect-free, as the flows wire them), and every lake row is compared
with the committed digest `tests/data/rows_digest.json`, made before the refactors of issue 12.

The digest keeps each row's strings, numbers and bools as they are, and each list of floats as a few numbers
(count, non-finite count, sum, sum of |x|, an index-weighted sum), floats compared with a relative tolerance of
1e-6: a change of code that changes rows fails here, naming the table, the row and the column.

The digest also keeps the SHA-256 of each dataset's corpus files. The rows are a function of those files, but the
files are not quite a function of the seed: MuJoCo's offscreen RGB under Mesa's llvmpipe differs by a few levels at
a few pixels in about one fresh process in six, and more often in later renders of one process (depth, masks and
annotations are exact), and H.264 spreads those pixels over later frames. So the build runs again in a fresh
process (up to CORPUS_TRIES times) until its files are those the digest was made on, and fails naming the datasets
whose files differ when they never are (a change of the generator: rewrite the digest).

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
CORPUS_TRIES = 6
# the Ego4D video's intrinsics are pinned to those the digest was made with, so that the digest follows the
# extraction only (COLMAP has its own test, test_colmap_intrinsics.py): COLMAP's raw estimate of then, used as it
# was read before the half-pixel correction (the centred principal point of egolake's convention is 95.5, 71.5)
PINNED_INTRINSICS = {"51006a05-ddf8-461e-8e83-32f442748c05": (117.32259879706722, 96.0, 72.0)}


def pinned_intrinsics(video):
    from tasks.camera.pinhole import Intrinsics

    f, cx, cy = PINNED_INTRINSICS[video.video_id]
    return Intrinsics(f, f, cx, cy)


def corpus_files(corpus: Path) -> list[dict]:
    """One SHA-256 per dataset over its files (relative paths and bytes), in the digest's row form."""
    rows = []
    for dataset in SEEDS:
        h = hashlib.sha256()
        for path in sorted(p for p in (corpus / dataset).rglob("*") if p.is_file()):
            h.update(str(path.relative_to(corpus)).encode() + b"\0" + hashlib.sha256(path.read_bytes()).digest())
        rows.append({"dataset": dataset, "sha256": h.hexdigest()})
    return rows


class OtherCorpus(Exception):
    """The generated files are not those the digest was made on (the build's process exits with OTHER_CORPUS)."""


OTHER_CORPUS = 3


def generate_corpus(corpus: Path, expected: list[dict] | None) -> list[dict]:
    """The digest's corpus under `corpus` and its files; OtherCorpus when they are not `expected` (None: any)."""
    from tasks.synth import FailureRates, generate

    # readable failures at their default rates; file-level ones (which fail a whole unit) off
    rates = FailureRates(malformed_annotation=0.0, corrupt_video=0.0)
    for dataset, seed in SEEDS.items():
        generate(dataset, corpus, clips=2, seed=seed, rates=rates, actions_per_video=2, pinhole_size=(192, 144),
                 fisheye_size=192, trajectory_hz=100.0, nymeria_15fps_fraction=1.0, progress=False)
    made = corpus_files(corpus)
    if expected is not None and made != expected:
        raise OtherCorpus(", ".join(m["dataset"] for m, e in zip(made, expected) if m != e))
    return made


def build_rows(out: Path, expected_corpus: list[dict] | None) -> dict[str, list[dict]]:
    """The lake rows of the digest's corpus, built under `out` (two actions of one video per dataset), and the
    corpus's files as `corpus`."""
    from egolake.lake import Lake
    from tasks.curate.episodes import CurationParams
    from tasks.curate.stage import curate_shard, publish_normalization
    from tasks.ingest.stage import plan_dataset
    from tasks.ingest.unit import IngestConfig, extract_unit

    corpus, lake = out / "corpus", Lake(str(out / "lake"))
    files = generate_corpus(corpus, expected_corpus)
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


def made_digest(out: Path, build: Path, expected_corpus: list[dict] | None) -> dict:
    """The digest of rows built under `build` by a fresh Python process, tried again (in another fresh process:
    later renders in one process differ more often) while its corpus is not `expected_corpus`."""
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    corpus = [] if expected_corpus is None else ["--corpus", json.dumps(expected_corpus)]
    for _ in range(CORPUS_TRIES):
        shutil.rmtree(build, ignore_errors=True)
        done = subprocess.run([sys.executable, __file__, "--out", str(out), str(build), *corpus], env=env,
                              timeout=900, capture_output=True, text=True)
        if done.returncode == 0:
            return json.loads(out.read_text())
        if done.returncode != OTHER_CORPUS:
            raise AssertionError(f"the build failed (exit {done.returncode}):\n{done.stderr[-3000:]}")
    raise AssertionError(f"the synthetic generator made other files than the digest's in {CORPUS_TRIES} fresh "
                         f"processes ({done.stdout.strip()}): a change of the generator rewrites the digest (--write)")


def _write(made: dict, path: Path) -> None:
    path.write_text("{\n" + ",\n".join(f"{json.dumps(t)}: [\n" + ",\n".join(json.dumps(r, sort_keys=True) for r in rows)
                                        + "\n]" for t, rows in made.items()) + "\n}\n")


def test_the_ingest_steps_give_the_rows_of_the_digest(tmp_path):
    expected = json.loads(DIGEST.read_text())
    made = made_digest(tmp_path / "digest.json", tmp_path / "build", expected["corpus"])
    assert set(SEEDS) == {r["dataset"] for r in made["trajectories"] if r["status"] == "ok"}
    found = differences(expected, made)
    assert not found, f"{len(found)} differences from {DIGEST.name}, e.g.:\n" + "\n".join(found[:20])


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    if sys.argv[1:2] == ["--out"] and len(sys.argv) in (4, 6):  # the test's build, in its own process
        expected_corpus = json.loads(sys.argv[5]) if len(sys.argv) == 6 else None
        try:
            _write(json.loads(json.dumps(digest(build_rows(Path(sys.argv[3]), expected_corpus)))), Path(sys.argv[2]))
        except OtherCorpus as other:
            print(f"other files for {other}")
            sys.exit(OTHER_CORPUS)
    elif sys.argv[1:] == ["--write"]:  # rows of a corpus that a second fresh process makes again
        with tempfile.TemporaryDirectory() as tmp:
            first = made_digest(Path(tmp) / "digest.json", Path(tmp) / "build", None)
            made = made_digest(Path(tmp) / "digest.json", Path(tmp) / "build", first["corpus"])
        DIGEST.parent.mkdir(exist_ok=True)
        _write(made, DIGEST)
        print(f"wrote {DIGEST}: " + ", ".join(f"{t} {len(r)} rows" for t, r in made.items()))
    else:
        sys.exit(__doc__)
