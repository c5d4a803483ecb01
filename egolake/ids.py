"""Deterministic identities: a clip's id and a video's shard never change between runs or machines."""
from __future__ import annotations

import hashlib
import uuid

# fixed forever: changing it would re-key every clip in every lake
NAMESPACE = uuid.UUID("6f2c1a9e-3b7d-5e4f-9a10-e601a4e5c0de")


def clip_id(dataset: str, video_id: str, annotation_key: str) -> str:
    """uuid5 over "<dataset>/<video_id>/<annotation_key>" (annotation key: the dataset's own annotation id or time)."""
    return str(uuid.uuid5(NAMESPACE, f"{dataset}/{video_id}/{annotation_key}"))


def shard_of(video_id: str, num_shards: int) -> int:
    """Stable shard of a video: the first 8 bytes of sha1(video_id) modulo the shard count."""
    if num_shards < 1:
        raise ValueError("num_shards must be >= 1")
    return int.from_bytes(hashlib.sha1(video_id.encode("utf-8")).digest()[:8], "big") % num_shards
