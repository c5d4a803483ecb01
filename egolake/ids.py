"""Deterministic identities: the same source record always gets the same clip id and the same shard."""
from __future__ import annotations

import hashlib
import uuid

NAMESPACE = uuid.UUID("6f1c3c9e-5a4b-4e0b-9f7d-2d8e1a0b7c11")


def clip_id(dataset: str, video_id: str, annotation_key: str) -> str:
    """uuid5 over (dataset, video id, annotation id or timestamp)."""
    return str(uuid.uuid5(NAMESPACE, f"{dataset}/{video_id}/{annotation_key}"))


def episode_id(clip_id_: str) -> str:
    """One clip gives at most one episode; the id differs from the clip id so the two are never confused."""
    return str(uuid.uuid5(NAMESPACE, f"episode/{clip_id_}"))


def shard_of(video_id: str, num_shards: int) -> int:
    """Stable across processes and Python versions (unlike hash()): a video always maps to the same shard."""
    digest = hashlib.sha1(video_id.encode()).digest()
    return int.from_bytes(digest[:8], "big") % num_shards
