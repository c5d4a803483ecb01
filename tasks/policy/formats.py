"""LeRobot dataset layouts on disk, one reader per codebase version.

Every reader answers the same questions, so the policy data loader (tasks/policy/data.py) never looks at a layout:
- `info`: meta/info.json (`fps`, `features` with dtype and shape per feature);
- `tasks`: task index -> task string;
- `stats`: feature -> {'mean', 'std', ...} as float64 arrays, over the whole dataset (read from `stats_file`);
- `episode_indices`, and per episode `data_file(e)` (the parquet holding its frames) and `video_file(e, key)`:
  the camera's mp4 and the time of the episode's first frame in it.

v2.0 and v2.1 (`LeRobotV2`) are read directly: one parquet per episode (`data_path` template) and one mp4 per
episode and camera (`video_path` template), so every episode's video starts at time 0; meta/episodes.jsonl,
meta/tasks.jsonl, and the stats of meta/stats.json (v2.0) or meta/episodes_stats.jsonl aggregated over episodes
(v2.1, which dropped stats.json). v3.0 (`LeRobotV3`) goes through lerobot's LeRobotDatasetMetadata: several episodes
share one parquet and one mp4, each episode starting at its `videos/<key>/from_timestamp`.

Only metadata is held; frames are read by the caller, column by column (`read_frames`, or `iter_frames` one data
file at a time).
"""
from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from egolake.errors import InputError

VERSIONS = ("v2.0", "v2.1", "v3.0")


def _json(path: Path):
    if not path.is_file():
        raise InputError(path, None, None, "missing meta file")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise InputError(path, None, None, f"not JSON: {exc}") from exc


def _jsonl(path: Path) -> list[dict]:
    if not path.is_file():
        raise InputError(path, None, None, "missing meta file")
    rows = []
    for number, line in enumerate(path.read_text().splitlines(), 1):
        if line.strip():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError as exc:
                raise InputError(path, f"line {number}", None, f"not JSON: {exc}") from exc
    return rows


def _as_arrays(stats: dict) -> dict[str, dict[str, np.ndarray]]:
    return {key: {name: np.asarray(value, dtype=np.float64) for name, value in feature.items()}
            for key, feature in stats.items()}


class LeRobotV2:
    """Codebase v2.0 / v2.1: files per episode, named by info.json's templates."""

    def __init__(self, root: Path, info: dict):
        self.root, self.info = root, info
        meta = root / "meta"
        episodes = _jsonl(meta / "episodes.jsonl")
        self.episode_indices = sorted(int(e["episode_index"]) for e in episodes)
        self.tasks = {int(t["task_index"]): str(t["task"]) for t in _jsonl(meta / "tasks.jsonl")}
        if info["codebase_version"] == "v2.0":
            self.stats_file = meta / "stats.json"
            self.stats = _as_arrays(_json(self.stats_file))
        else:
            from lerobot.datasets.compute_stats import aggregate_stats

            self.stats_file = meta / "episodes_stats.jsonl"
            self.stats = aggregate_stats([_as_arrays(row["stats"]) for row in _jsonl(self.stats_file)])

    def _path(self, template_key: str, episode_index: int, **names) -> Path:
        chunk = episode_index // int(self.info["chunks_size"])
        return self.root / self.info[template_key].format(episode_chunk=chunk, episode_index=episode_index, **names)

    def data_file(self, episode_index: int) -> Path:
        return self._path("data_path", episode_index)

    def video_file(self, episode_index: int, key: str) -> tuple[Path, float]:
        return self._path("video_path", episode_index, video_key=key), 0.0


class LeRobotV3:
    """Codebase v3.0, through lerobot's own metadata reader (the format's reference implementation). Only the
    episodes' file and time columns are kept: the per-episode stats columns would cost far more than the frames'
    state and action for a large dataset."""

    def __init__(self, root: Path, info: dict):
        from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

        for required in ("meta/tasks.parquet", "meta/episodes", "meta/stats.json"):
            if not (root / required).exists():
                raise InputError(root / required, None, None, "missing meta file")
        for table in [root / "meta" / "tasks.parquet", *sorted((root / "meta" / "episodes").rglob("*.parquet"))]:
            _check_parquet(table)
        os.environ.setdefault("HF_HUB_OFFLINE", "1")  # a local root only: never fall back to the hub
        self.root, self.info, self.stats_file = root, info, root / "meta" / "stats.json"
        meta = LeRobotDatasetMetadata(repo_id=f"local/{root.name}", root=root)
        kept = [c for c in meta.episodes.column_names
                if c == "episode_index" or c.startswith(("data/", "videos/")) and not c.endswith("to_timestamp")]
        columns = meta.episodes.select_columns(kept).to_dict()
        self.episode_indices = [int(e) for e in columns.pop("episode_index")]
        self.episodes = {name: dict(zip(self.episode_indices, values)) for name, values in columns.items()}
        self.tasks = {int(row.task_index): str(task) for task, row in meta.tasks.iterrows()}
        self.stats = _as_arrays(meta.stats or {})

    def _file(self, prefix: str, episode_index: int) -> dict:
        return {"chunk_index": int(self.episodes[f"{prefix}/chunk_index"][episode_index]),
                "file_index": int(self.episodes[f"{prefix}/file_index"][episode_index])}

    def data_file(self, episode_index: int) -> Path:
        return self.root / self.info["data_path"].format(**self._file("data", episode_index))

    def video_file(self, episode_index: int, key: str) -> tuple[Path, float]:
        path = self.info["video_path"].format(video_key=key, **self._file(f"videos/{key}", episode_index))
        return self.root / path, float(self.episodes[f"videos/{key}/from_timestamp"][episode_index])


def _check_parquet(path: Path) -> None:
    """lerobot reads the meta tables through `datasets`, whose error names no file."""
    import pyarrow.parquet as pq

    try:
        pq.read_metadata(path)
    except (OSError, ValueError) as exc:  # pyarrow's ArrowInvalid is a ValueError
        raise InputError(path, None, None, f"not a readable Parquet file ({exc}); a recording stopped before its "
                                           f"end leaves one like this: record or export the dataset again") from exc


def open_dataset(root: str | Path) -> LeRobotV2 | LeRobotV3:
    """The reader for the dataset at `root`, chosen by meta/info.json's codebase_version."""
    root = Path(root)
    info_path = root / "meta" / "info.json"
    if not info_path.is_file():
        raise InputError(info_path, None, None, "not a LeRobot dataset (no meta/info.json)")
    info = _json(info_path)
    version = info.get("codebase_version")
    if version not in VERSIONS:
        raise InputError(info_path, None, "codebase_version",
                         f"{version!r} is not a LeRobot layout this reader knows ({', '.join(VERSIONS)})")
    missing = [k for k in ("fps", "features", "data_path", "chunks_size") if k not in info]
    if missing:
        raise InputError(info_path, None, missing[0], "missing from info.json")
    return LeRobotV3(root, info) if version == "v3.0" else LeRobotV2(root, info)


def camera_keys(dataset) -> list[str]:
    return [key for key, ft in dataset.info["features"].items() if ft["dtype"] in ("video", "image")]


def data_files(dataset, episodes=None) -> list[Path]:
    """The parquet files holding the frames of `episodes` (default: every episode), each checked to exist."""
    files = list(dict.fromkeys(dataset.data_file(e) for e in (dataset.episode_indices if episodes is None
                                                                 else episodes)))
    absent = [f for f in files if not f.is_file()]
    if absent:
        raise InputError(absent[0], None, None, f"data file missing ({len(absent)} of {len(files)} listed by the "
                                                f"episodes metadata are absent)")
    if not files:
        raise InputError(dataset.root / "meta", None, None, "no episodes")
    return files


def _read(dataset, files: list[Path], columns: list[str], episodes) -> pa.Table:
    try:
        table = pq.ParquetDataset(files).read(columns=columns)
    except pa.ArrowInvalid as exc:
        for path in files:  # the error path only: name the first file without a column
            missing = [c for c in columns if c not in pq.read_schema(path).names]
            if missing:
                raise InputError(path, None, missing[0], "column missing from the data file") from exc
        raise InputError(dataset.root / "data", None, None, f"cannot read columns {columns}: {exc}") from exc
    if episodes is not None:  # v3.0 files hold several episodes: keep the asked ones
        table = table.filter(pc.is_in(table.column("episode_index"), pa.array(list(episodes), pa.int64())))
    return table.sort_by("index")


def read_frames(dataset, columns: list[str], episodes=None) -> pa.Table:
    """The named columns of every frame of `episodes` (default: all), sorted by the global `index` (each episode
    one contiguous run). `columns` must include episode_index when `episodes` is given."""
    return _read(dataset, data_files(dataset, episodes), columns, episodes)


def iter_frames(dataset, columns: list[str], episodes=None) -> Iterator[pa.Table]:
    """As read_frames, one data file at a time: for passes over a dataset larger than memory."""
    for path in data_files(dataset, episodes):
        yield _read(dataset, [path], columns, episodes)


def video_frame_count(path: Path, key: str) -> int:
    """The frames of an mp4 as its container header declares them (no decoding), or its duration x rate."""
    import av

    if not path.is_file():
        raise InputError(path, None, key, "video file missing")
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            if stream.frames:
                return int(stream.frames)
            seconds = float(stream.duration * stream.time_base) if stream.duration else container.duration / 1e6
            return int(round(seconds * float(stream.average_rate)))
    except (av.error.FFmpegError, IndexError, TypeError) as exc:
        raise InputError(path, None, key, f"cannot read the video's header: {exc}") from exc
