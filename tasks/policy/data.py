"""Training data: LeRobot datasets (codebase v2.0, v2.1 or v3.0; tasks/policy/formats.py) mixed by explicit weights.

A source is one dataset root with a weight and a feature mapping (tasks/policy/mapping.py: which cameras fill the
policy's image slots, which state and action columns are used, the dims and fps the dataset must have). Each source
is normalized with its own mean/std (the dataset's stats, restricted to the mapped columns; for a mixture of
`egolake merge`, the stats it recorded over the episodes it takes), then zero-padded to the policy's 32 dims, so
datasets of different dims train together; masks say which dims and which chunk steps are real.

Sample n of a run is drawn from a generator seeded by (seed, n) alone: its source (by weight), its frame
(uniform within the source), its flow-matching noise and time. So the data does not depend on the number of
DataLoader workers or data-parallel ranks, and a resumed run continues exactly where it stopped. With `shift`, each
camera image is also translated by up to that many pixels (edge-padded, drawn from the same generator after the
noise and time): a policy post-trained on a few dozen demos otherwise fits the pixels of their layouts.

Frames are decoded in one sequential pass per video file (random access into AV1 costs a seek per frame) at the
policy's image size and held in memory as uint8: about 27 kB per camera frame at 96 px. Besides them only the mapped
state and action columns are held; the reader keeps the metadata alone.

With the VLM frozen and no augmentation, a frame's prefix (its images and prompt through the VLM) is the same at
every step, so the trainer may run it once per frame (tasks/policy/train.py) and hand the dataset each source's
`PrefixTable`: samples then carry the frame's per-layer keys/values instead of its images and tokens.
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import torch
import torch.nn.functional as F

from egolake.errors import EgolakeError, InputError
from tasks.policy.config import PolicyConfig
from tasks.policy.formats import camera_keys, open_dataset, read_frames
from tasks.policy.mapping import FeatureMapping, load_mapping, mapping_from_dict

STD_FLOOR = 1e-6
RESIZE_BATCH = 64  # a constant column (e.g. a padding dim) is centred, not blown up


@dataclass(frozen=True)
class Source:
    root: str
    weight: float = 1.0
    mapping: FeatureMapping | None = None  # None = every camera in the dataset's order, all state/action columns
    # what a mixture manifest (egolake merge) fixes besides: the source's name in the mixture, the episodes it
    # takes (None = all), its normalization stats (None = the dataset's meta stats) and the dataset's fingerprint
    # when merged (a dataset changed since is refused: the stats would no longer be its own)
    label: str | None = None
    episodes: tuple[int, ...] | None = None
    stats: dict | None = None
    fingerprint: str | None = None

    @property
    def name(self) -> str:
        return self.label or Path(self.root).name


def parse_source(spec: str) -> Source:
    """'ROOT[:WEIGHT][@MAPPING]': a dataset root, optionally its sampling weight (a relative ratio, default 1) and
    its feature mapping: a shipped name (tasks/policy/mappings/NAME.yaml, e.g. `bridge_orig_lerobot`) or a path
    ending in .yaml or .yml; without one, every camera and every state/action column is used.

    A spec that names an existing path whole is a root, whatever ':' or '@' it holds. Otherwise the mapping is
    what follows the last '@' (so a mapping path cannot contain '@'), and the weight what follows the last ':'
    before it, when that is a number: `/data/bridge:0.5@bridge_orig_lerobot`, `/data/a@b/ds@./port.yaml`."""
    if os.path.exists(spec):
        return Source(spec)
    rest, at, mapping = spec.rpartition("@")
    if at and rest and mapping:
        return replace(_root_and_weight(rest), mapping=load_mapping(mapping))
    return _root_and_weight(spec)


def _root_and_weight(spec: str) -> Source:
    root, sep, weight = spec.rpartition(":")
    if sep and root and not os.path.exists(spec):
        try:
            return Source(root, float(weight))
        except ValueError:
            pass
    return Source(spec)


@dataclass
class LoadedSource:
    source: Source
    mapping: FeatureMapping
    fps: int
    fingerprint: str
    state: np.ndarray  # (N, Ds) normalized, float32
    action: np.ndarray  # (N, Da) normalized
    episode_end: np.ndarray  # (N,) exclusive end index of each frame's episode
    task_tokens: np.ndarray  # (N, T) token ids of each frame's instruction
    task_mask: np.ndarray  # (N, T)
    images: np.ndarray  # (N, cameras, S, S, 3) uint8
    stats: dict = field(default_factory=dict)  # {'state': {'mean','std'}, 'action': {...}} over the mapped columns

    def __len__(self) -> int:
        return len(self.state)

    def describe(self) -> dict:
        return {"root": os.path.abspath(self.source.root), "name": self.source.name, "weight": self.source.weight,
                "fps": self.fps, "frames": len(self), "fingerprint": self.fingerprint,
                "mapping": asdict(self.mapping), "stats": self.stats,
                "episodes": None if self.source.episodes is None else list(self.source.episodes)}


def dataset_fingerprint(root: Path) -> str:
    """Content identity of a dataset: its metadata files in full, and every data and video file's name and size."""
    digest = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        rel = path.relative_to(root).as_posix()
        digest.update(rel.encode())
        if rel.startswith("meta/") and path.suffix in (".json", ".jsonl"):
            digest.update(path.read_bytes())
        else:
            digest.update(str(path.stat().st_size).encode())
    return digest.hexdigest()[:16]


def default_mapping(dataset) -> FeatureMapping:
    return FeatureMapping(image_keys=tuple(camera_keys(dataset)))


def _columns(array: np.ndarray, columns: tuple[int, ...] | None) -> np.ndarray:
    return array if columns is None else array[..., list(columns)]


def _width(dataset, key: str) -> int:
    return int(np.prod(dataset.info["features"][key]["shape"]))


def check_mapping(dataset, mapping: FeatureMapping, num_cameras: int) -> None:
    """The mapping against meta/info.json: its features are there, with the dims and fps it expects."""
    info = dataset.root / "meta" / "info.json"
    named = f"the mapping '{mapping.name}'" if mapping.name else "the default mapping"
    features = dataset.info["features"]
    for key in (*mapping.image_keys, mapping.state_key, mapping.action_key):
        if key not in features:
            raise InputError(info, None, key, f"named by {named} but absent (the dataset has {sorted(features)})")
    if mapping.fps is not None and dataset.info["fps"] != mapping.fps:
        raise InputError(info, None, "fps", f"{dataset.info['fps']}, {named} expects {mapping.fps}")
    for key in mapping.image_keys:
        if features[key]["dtype"] != "video":
            raise InputError(info, None, key, f"dtype '{features[key]['dtype']}': only video cameras are read")
    for key, dims, columns in ((mapping.state_key, mapping.state_dims, mapping.state_columns),
                               (mapping.action_key, mapping.action_dims, mapping.action_columns)):
        width = _width(dataset, key)
        if dims is not None and width != dims:
            raise InputError(info, None, key, f"has {width} dims, {named} expects {dims}")
        if columns is not None and max(columns) >= width:
            raise InputError(info, None, key, f"has {width} columns, {named} asks for {list(columns)}")
    if len(mapping.image_keys) > num_cameras:
        raise EgolakeError(f"{dataset.root}: {len(mapping.image_keys)} cameras mapped, the policy has "
                           f"{num_cameras} slots")


def mapped_vectors(dataset, table: pa.Table, key: str, columns: tuple[int, ...] | None) -> np.ndarray:
    """(N, len(columns)) float32 of a list column's mapped columns, every row checked for its declared width and for
    NaN/inf: the data file and frame of the first bad row are named."""
    width = _width(dataset, key)
    column = table.column(key).combine_chunks()
    lengths = pc.fill_null(pc.list_value_length(column), -1).to_numpy()
    values = column.flatten().to_numpy(zero_copy_only=False).astype(np.float32, copy=False)
    bad = np.flatnonzero(lengths != width)
    problem = None
    if bad.size:
        found = lengths[bad[0]]
        problem = (f"has {found} values, meta/info.json declares {width}" if found >= 0 else
                   "has no value (null, or the data file lacks the column)")
    else:
        values = values.reshape(len(table), width)
        bad = np.flatnonzero(~np.isfinite(values).all(axis=1))
        if bad.size:
            problem = f"NaN or infinite value ({bad.size} frames)"
    if problem:
        frame = bad[0]
        episode = int(table.column("episode_index")[frame].as_py())
        raise InputError(dataset.data_file(episode), f"frame {table.column('index')[frame].as_py()} "
                                                     f"(episode {episode})", key, problem)
    return _columns(values, columns)


def _normalizer(dataset, key: str, columns) -> dict:
    stats = dataset.stats.get(key, {})
    if "mean" not in stats or "std" not in stats:
        raise InputError(dataset.stats_file, None, key, "no mean/std")
    width = _width(dataset, key)
    if stats["mean"].shape != (width,) or stats["std"].shape != (width,):
        raise InputError(dataset.stats_file, None, key,
                         f"stats of shape {stats['mean'].shape}, meta/info.json declares {width} dims")
    return normalizer(_columns(stats["mean"], columns), _columns(stats["std"], columns))


def normalizer(mean, std) -> dict:
    return {"mean": np.asarray(mean, dtype=np.float64).tolist(),
            "std": np.maximum(np.asarray(std, dtype=np.float64), STD_FLOOR).tolist()}


def normalize(values: np.ndarray, stats: dict) -> np.ndarray:
    return ((values - np.asarray(stats["mean"])) / np.asarray(stats["std"])).astype(np.float32)


def denormalize(values: np.ndarray, stats: dict) -> np.ndarray:
    return values * np.asarray(stats["std"]) + np.asarray(stats["mean"])


def resize_frames(frames: torch.Tensor, size: int) -> np.ndarray:
    """(T, 3, H, W) float in [0, 1] -> (T, size, size, 3) uint8, antialiased."""
    if frames.shape[-1] != size or frames.shape[-2] != size:
        frames = F.interpolate(frames, size=(size, size), mode="bilinear", antialias=True, align_corners=False)
    return (frames.clamp(0, 1) * 255).round().to(torch.uint8).permute(0, 2, 3, 1).numpy()


def _decode_camera(dataset, key: str, timestamps: np.ndarray, episode_index: np.ndarray, episode_end: np.ndarray,
                   size: int) -> np.ndarray:
    """Every frame of one camera, decoded file by file in one sequential pass (PyAV), matched to the dataset's
    frames by time within the file (an episode's frames start at the time the reader gives for it: 0 where each
    episode has its own file, v2.x; its `from_timestamp` in a shared file, v3.0)."""
    import av

    fps = dataset.info["fps"]
    out = np.zeros((len(timestamps), size, size, 3), dtype=np.uint8)
    filled = np.zeros(len(timestamps), dtype=bool)
    wanted: dict[Path, dict[int, list[int]]] = {}
    for first in np.unique(episode_end, return_index=True)[1]:  # each episode is one run of rows
        rows = np.arange(first, episode_end[first])
        path, start = dataset.video_file(int(episode_index[first]), key)
        frame_numbers = np.round((timestamps[rows] + start) * fps).astype(int)
        by_frame = wanted.setdefault(path, {})
        for row, k in zip(rows, frame_numbers):
            by_frame.setdefault(int(k), []).append(int(row))
    pending_rows: list[list[int]] = []
    pending: list[np.ndarray] = []

    def flush():  # resizing in batches: one interpolate call per RESIZE_BATCH frames
        if pending:
            batch = torch.from_numpy(np.stack(pending)).permute(0, 3, 1, 2).float() / 255.0
            for rows, image in zip(pending_rows, resize_frames(batch, size)):
                out[rows] = image
                filled[rows] = True
            pending.clear(), pending_rows.clear()

    for path, by_frame in wanted.items():
        if not path.is_file():
            raise InputError(path, None, key, "video file missing")
        try:
            with av.open(str(path)) as container:
                stream = container.streams.video[0]
                stream.thread_type = "AUTO"
                for frame in container.decode(stream):
                    rows = by_frame.get(int(round(frame.time * fps)))
                    if rows:
                        pending.append(frame.to_ndarray(format="rgb24"))
                        pending_rows.append(rows)
                        if len(pending) == RESIZE_BATCH:
                            flush()
        except av.error.FFmpegError as exc:
            raise InputError(path, None, key, f"cannot decode: {exc}") from exc
        flush()
        unfilled = [row for rows in by_frame.values() for row in rows if not filled[row]]
        if unfilled:
            episode = int(episode_index[unfilled[0]])
            raise InputError(path, f"episode {episode}", key,
                             f"{len(unfilled)} frames of the parquet have no video frame at their timestamp (first "
                             f"at t = {timestamps[unfilled[0]]:.3f} s): the video is shorter than its parquet")
    return out


def load_source(source: Source, cfg: PolicyConfig, tokenizer) -> LoadedSource:
    dataset = open_dataset(source.root)
    mapping = source.mapping or default_mapping(dataset)
    check_mapping(dataset, mapping, cfg.num_cameras)
    fingerprint = dataset_fingerprint(dataset.root)
    if source.fingerprint is not None and fingerprint != source.fingerprint:
        raise EgolakeError(f"{dataset.root}: the dataset changed since it was merged (fingerprint {fingerprint}, the "
                           f"mixture recorded {source.fingerprint}): run `egolake merge` again")
    unknown = sorted(set(source.episodes or ()) - set(dataset.episode_indices))
    if unknown:
        raise InputError(dataset.root / "meta", None, "episode_index",
                         f"the mixture takes episode {unknown[0]}, which the episodes metadata does not list")
    table = read_frames(dataset, [mapping.state_key, mapping.action_key, "episode_index", "index", "timestamp",
                                  "task_index"], source.episodes)
    state = mapped_vectors(dataset, table, mapping.state_key, mapping.state_columns)
    action = mapped_vectors(dataset, table, mapping.action_key, mapping.action_columns)
    if state.shape[1] > cfg.state_dim or action.shape[1] > cfg.action_dim:
        raise EgolakeError(f"{source.root}: state/action dims {state.shape[1]}/{action.shape[1]} exceed the policy's "
                           f"{cfg.state_dim}/{cfg.action_dim}")
    episode_index = table.column("episode_index").to_numpy()
    # frames are sorted by global index, so each episode is one contiguous run
    boundaries = np.flatnonzero(np.diff(episode_index)) + 1
    if len(episode_index) and len(boundaries) + 1 != len(np.unique(episode_index)):
        raise InputError(dataset.root / "data", None, "index", "an episode's frames are not one run of indices")
    ends = np.append(boundaries, len(episode_index))
    episode_end = np.repeat(ends, np.diff(np.concatenate([[0], ends])))
    if source.stats is not None:  # a mixture's: computed by egolake merge over exactly these frames
        stats = {part: normalizer(source.stats[part]["mean"], source.stats[part]["std"])
                 for part in ("state", "action")}
        if (len(stats["state"]["mean"]), len(stats["action"]["mean"])) != (state.shape[1], action.shape[1]):
            raise EgolakeError(f"{source.root}: the mixture's stats do not have the mapped state/action dims "
                               f"{state.shape[1]}/{action.shape[1]}")
    else:
        stats = {"state": _normalizer(dataset, mapping.state_key, mapping.state_columns),
                 "action": _normalizer(dataset, mapping.action_key, mapping.action_columns)}
    task_index = table.column("task_index").to_numpy()
    unknown = sorted(set(np.unique(task_index).tolist()) - set(dataset.tasks))
    if unknown:
        raise InputError(dataset.root / "meta", None, "task_index",
                         f"frames name task {unknown[0]}, which the tasks metadata does not list")
    encoded = {i: tokenizer.encode(text) for i, text in dataset.tasks.items()}
    timestamps = table.column("timestamp").to_numpy()
    images = np.zeros((len(state), cfg.num_cameras, cfg.vision.image_size, cfg.vision.image_size, 3), np.uint8)
    for slot, key in enumerate(mapping.image_keys):
        images[:, slot] = _decode_camera(dataset, key, timestamps, episode_index, episode_end, cfg.vision.image_size)
    return LoadedSource(
        source=source, mapping=mapping, fps=int(dataset.info["fps"]), fingerprint=fingerprint,
        state=normalize(state, stats["state"]), action=normalize(action, stats["action"]), episode_end=episode_end,
        task_tokens=np.stack([encoded[int(i)][0] for i in task_index]),
        task_mask=np.stack([encoded[int(i)][1] for i in task_index]), images=images, stats=stats,
    )


@dataclass
class PrefixTable:
    """One source's frames through the frozen prefix: keys and values (N, depth, kv_heads, L, head_dim) with RoPE
    applied, as Pi0.prefix_cache returns them, and which of the L prefix tokens are real (N, L)."""

    keys: np.ndarray
    values: np.ndarray
    valid: np.ndarray

    @staticmethod
    def bytes_per_frame(cfg: PolicyConfig) -> int:
        return 2 * cfg.lm.depth * cfg.lm.num_kv_heads * cfg.prefix_length * cfg.lm.head_dim * 4 + cfg.prefix_length


def prefix_inputs(source: LoadedSource, frames, cfg: PolicyConfig, images: np.ndarray | None = None) -> dict:
    """What the prefix reads of frame(s) `frames` (an index or an index array): model images (the frames' own unless
    given), which camera slots are filled, the instruction's tokens and mask."""
    images = source.images[frames] if images is None else images
    filled = np.arange(cfg.num_cameras) < len(source.mapping.image_keys)
    return {"images": to_model_images(images),
            "image_mask": np.broadcast_to(filled, (*np.shape(frames), cfg.num_cameras)).copy(),
            "tokens": source.task_tokens[frames], "token_mask": source.task_mask[frames]}


def prefix_table(source: LoadedSource, cfg: PolicyConfig, run_prefix, device, batch: int = 64,
                 advance=lambda frames: None) -> PrefixTable:
    """Every frame of `source` through `run_prefix` (Pi0.prefix_cache), `batch` frames at a time."""
    return prefix_table_of(len(source), lambda rows: prefix_inputs(source, rows, cfg), run_prefix, device, batch,
                           advance)


def prefix_table_of(count: int, inputs_of, run_prefix, device, batch: int = 64,
                    advance=lambda frames: None) -> PrefixTable:
    """`count` frames through `run_prefix`; `inputs_of(rows)` gives the frames' inputs as `prefix_inputs` does."""
    keys = values = valid = None
    for first in range(0, count, batch):
        inputs = inputs_of(np.arange(first, min(first + batch, count)))
        with torch.no_grad():
            kv, mask = run_prefix(*(torch.from_numpy(inputs[k]).to(device)
                                    for k in ("images", "image_mask", "tokens", "token_mask")))
        k = torch.stack([layer_k for layer_k, _ in kv], dim=1).float().cpu().numpy()
        v = torch.stack([layer_v for _, layer_v in kv], dim=1).float().cpu().numpy()
        if keys is None:
            keys = np.empty((count, *k.shape[1:]), np.float32)
            values, valid = np.empty_like(keys), np.empty((count, mask.shape[1]), bool)
        rows = slice(first, first + len(k))
        keys[rows], values[rows], valid[rows] = k, v, mask.cpu().numpy()
        advance(len(k))
    return PrefixTable(keys, values, valid)


def action_chunk(actions: np.ndarray, index: int, episode_end: int, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Actions index .. index+H-1 of the frame's episode; past the episode's end the last action repeats and the
    step is marked padded (as LeRobot's delta_timestamps do)."""
    steps = index + np.arange(horizon)
    is_pad = steps >= episode_end
    return actions[np.minimum(steps, episode_end - 1)], is_pad


def to_model_images(images: np.ndarray) -> np.ndarray:
    """uint8 (..., S, S, 3) -> float32 (..., 3, S, S) in [-1, 1], as SigLIP expects."""
    return np.moveaxis(images, -1, -3).astype(np.float32) / 127.5 - 1.0


def pad(values: np.ndarray, dims: int) -> np.ndarray:
    out = np.zeros((*values.shape[:-1], dims), dtype=np.float32)
    out[..., : values.shape[-1]] = values
    return out


def random_shift(images: np.ndarray, shift: int, rng: np.random.Generator) -> np.ndarray:
    """Each image of (C, S, S, 3) translated by its own offset in [-shift, shift]^2, borders edge-padded."""
    size = images.shape[1]
    padded = np.pad(images, ((0, 0), (shift, shift), (shift, shift), (0, 0)), mode="edge")
    offsets = rng.integers(0, 2 * shift + 1, size=(len(images), 2))
    return np.stack([padded[c, dy : dy + size, dx : dx + size] for c, (dy, dx) in enumerate(offsets)])


class MixtureDataset(torch.utils.data.Dataset):
    """Sample n -> one training example; see the module docstring for how n decides everything."""

    def __init__(self, sources: list[LoadedSource], cfg: PolicyConfig, seed: int, shift: int = 0,
                 prefixes: list[PrefixTable] | None = None):
        if not sources:
            raise EgolakeError("no training data: give at least one --data ROOT")
        weights = np.array([s.source.weight for s in sources], dtype=np.float64)
        if (weights <= 0).any():
            raise EgolakeError(f"source weights must be positive, got {weights.tolist()}")
        empty = [s.source.root for s in sources if len(s) == 0]
        if empty:
            raise EgolakeError(f"sources without frames: {empty}")
        if shift < 0:
            raise EgolakeError(f"image shift must be >= 0 pixels, got {shift}")
        if prefixes is not None and (shift or len(prefixes) != len(sources)):
            raise EgolakeError("precomputed prefixes need one table per source and no image shift")
        self.sources, self.cfg, self.seed, self.shift, self.prefixes = sources, cfg, seed, shift, prefixes
        self.probabilities = weights / weights.sum()

    def __len__(self) -> int:  # samples are drawn with replacement; the sampler decides how many
        return 2**62

    def draw(self, n: int) -> tuple[np.random.Generator, int, int]:
        """Sample n's generator, source and frame; the generator goes on to draw its noise and time."""
        rng = np.random.default_rng([self.seed, int(n)])
        s = int(rng.choice(len(self.sources), p=self.probabilities))
        return rng, s, int(rng.integers(len(self.sources[s])))

    def __getitem__(self, n: int) -> dict[str, np.ndarray]:
        rng, s, i = self.draw(n)
        source = self.sources[s]
        actions, is_pad = action_chunk(source.action, i, int(source.episode_end[i]), self.cfg.chunk)
        noise = rng.standard_normal((self.cfg.chunk, self.cfg.action_dim)).astype(np.float32)
        time = np.float32(rng.beta(1.5, 1.0) * 0.999 + 0.001)
        if self.prefixes is not None:
            table = self.prefixes[s]
            prefix = {"prefix_keys": table.keys[i], "prefix_values": table.values[i], "prefix_valid": table.valid[i]}
        else:
            images = random_shift(source.images[i], self.shift, rng) if self.shift else source.images[i]
            prefix = prefix_inputs(source, i, self.cfg, images)
        return {
            **prefix,
            "state": pad(source.state[i], self.cfg.state_dim),
            "action": pad(actions, self.cfg.action_dim),
            "action_is_pad": is_pad,
            "action_dim_mask": (np.arange(self.cfg.action_dim) < source.action.shape[1]).astype(np.float32),
            "noise": noise,
            "time": time,
            "source": s,
        }


class SampleOrder(torch.utils.data.Sampler):
    """The sample numbers one rank reads: optimizer step k, micro-batch m holds samples
    (k * accum + m) * global_batch + rank * local_batch + [0, local_batch)."""

    def __init__(self, start_step: int, steps: int, accum: int, local_batch: int, rank: int, world: int):
        self.start_step, self.steps, self.accum = start_step, steps, accum
        self.local_batch, self.rank, self.world = local_batch, rank, world

    def __len__(self) -> int:
        return (self.steps - self.start_step) * self.accum * self.local_batch

    def __iter__(self):
        global_batch = self.local_batch * self.world
        for micro in range(self.start_step * self.accum, self.steps * self.accum):
            first = micro * global_batch + self.rank * self.local_batch
            yield from range(first, first + self.local_batch)


def manifest(sources: list[LoadedSource], mixture: str | None = None) -> dict:
    """The data manifest stored with every checkpoint and fingerprinted into the lake's records; `mixture` names
    the egolake merge mixture the checkpoint descends from (its sources', or its init checkpoint's): the lineage
    evaluation rows carry."""
    described = [s.describe() for s in sources]
    # a subset's episodes and a mixture's stats decide the data too; plain sources keep their former fingerprint
    keys = ("fingerprint", "weight", "mapping")
    identity = [{**{k: d[k] for k in keys}, **({"episodes": d["episodes"], "stats": d["stats"]}
                                               if s.source.episodes is not None or s.source.stats is not None else {})}
                for s, d in zip(sources, described)]
    fingerprint = hashlib.sha256(json.dumps(identity, sort_keys=True).encode())
    return {"fingerprint": fingerprint.hexdigest()[:16], "mixture": mixture, "sources": described}


def mixture_sources(mixture: dict) -> list[Source]:
    """The sources of a mixture manifest (egolake merge; tasks/merge/mixture.py), each with its weight, mapping,
    episodes, stats and fingerprint as merged."""
    return [Source(root=s["root"], weight=float(s["weight"]), mapping=mapping_from_dict(s["mapping"]),
                   label=s["name"], episodes=None if s["episode_indices"] is None else tuple(s["episode_indices"]),
                   stats=s["stats"], fingerprint=s["fingerprint"])
            for s in mixture["sources"]]

