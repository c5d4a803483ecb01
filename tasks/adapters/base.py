"""What every adapter produces: candidate clips, the videos they come from, and the candidates it dropped.

An adapter reads annotation files only (cheap); videos are opened later, once per video, by the extraction
stage. Bad annotation records never raise out of an adapter: they become `Reject`s that name the file, the
record and the field, and the run goes on.

Names read from annotations (video ids, participant ids, take folders) become paths only through `safe_join`, and
every file a `VideoSource` points at is checked, symlinks resolved, to lie under the source root: a hostile id
such as `../../elsewhere` or a symlink out of the dataset is an `unsafe_path` reject, and nothing outside the root
is ever opened.
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from egolake.errors import InputError, MetadataMismatchError, UnsafePathError
from egolake.ids import clip_id

# Candidate window around a narration time when the dataset has no segment (the original's [t - 2 s, t + 2 s)).
WINDOW_BEFORE_S = 2.0
WINDOW_AFTER_S = 2.0


@dataclass(frozen=True)
class Camera:
    """Intrinsics of the frames as delivered in the video file (after any rotation of the MP4 export)."""

    model: str  # 'pinhole' (params fx, fy, cx, cy) | 'fisheye624' (15 Aria params)
    width: int
    height: int
    params: tuple[float, ...]


# In the instance masks beside a video (VideoSource.mask_dir), the label of the wearer's hand
# (docs/synthetic-corpus.md): the synthetic corpus writes it, the extraction keeps those pixels out of the background.
HAND_ID = 255


@dataclass
class VideoSource:
    dataset: str
    video_id: str
    path: Path
    fps: float
    width: int
    height: int
    camera: Camera | None  # None: intrinsics must be estimated from the video (Ego4D)
    fingerprint: str
    root: Path  # the dataset root: every file of this video lies under it
    # Aria MPS closed-loop trajectory and the MP4 -> device clock offset, when the dataset ships them
    slam_trajectory: Path | None = None
    device_offset_ns: int | None = None
    t_device_camera: tuple | None = None  # 4x4 as nested tuples
    extras: dict = field(default_factory=dict)
    # why the file cannot be read, found while listing: the unit that owns the video fails with it (and a rerun
    # retries it once repaired), rather than its clips silently disappearing from the plan
    unreadable: str | None = None
    duration: float | None = None  # seconds, from the container; None when unknown

    def __post_init__(self):
        # the side files are found next to the video, not named by annotations: a symlink could still lead out
        for field_, path in (("video", self.path), ("depth", self.depth_dir), ("masks", self.mask_dir),
                             ("slam_trajectory", self.slam_trajectory),
                             ("camera_pose_file", self.extras.get("camera_pose_file"))):
            if path is not None:
                require_inside(self.root, Path(path), record=self.video_id, field=field_)

    @property
    def depth_dir(self) -> Path | None:
        """The `sensor` depth stream beside the video: `<stem>_depth/%06d.png`, uint16 millimetres."""
        d = self.path.with_name(self.path.stem + "_depth")
        return d if d.is_dir() else None

    @property
    def mask_dir(self) -> Path | None:
        """Instance masks beside the video (synthetic corpus): `<stem>_masks/%06d.png` + instances.json."""
        d = self.path.with_name(self.path.stem + "_masks")
        return d if d.is_dir() else None


@dataclass
class Reject:
    dataset: str
    reason: str
    file: str
    record: str | None = None
    field: str | None = None
    message: str | None = None
    video_id: str | None = None
    annotation_uid: str | None = None


@dataclass
class Candidates:
    dataset: str
    clips: list[dict] = field(default_factory=list)  # `clips` rows without `shard` (the planner adds it)
    videos: dict[str, VideoSource] = field(default_factory=dict)
    rejects: list[Reject] = field(default_factory=list)

    def reject(self, reason: str, file, record=None, field_=None, message=None, video_id=None, annotation_uid=None):
        self.rejects.append(Reject(self.dataset, reason, str(file), None if record is None else str(record), field_,
                                   message, video_id, annotation_uid))

    def reject_video(self, exc: InputError, video_id: str) -> None:
        """A video that cannot be used: its clips are dropped with the reason, the other videos go on."""
        reason = ("unsafe_path" if isinstance(exc, UnsafePathError) else
                  "metadata_mismatch" if isinstance(exc, MetadataMismatchError) else "unreadable_video_metadata")
        self.reject(reason, exc.file, exc.record, exc.field, exc.problem, video_id)

    def add_clip(self, video: VideoSource, annotation_uid: str, narration: str, verb: str, obj: str,
                 instruction: str, t_narration: float | None, t_start: float, t_end: float,
                 from_segment: bool, *, file, record, time_field: str) -> None:
        """One candidate clip; one whose time lies outside its video is a `timestamp_out_of_range` reject naming
        the annotation's file, record and time field (it would fail its whole unit at decoding, siblings too)."""
        t = t_start if t_narration is None else t_narration
        if t < 0 or t_end <= 0 or (video.duration is not None and t > video.duration):
            known = f"0-{video.duration:g} s" if video.duration is not None else "from 0 s"
            self.reject("timestamp_out_of_range", file, record, time_field,
                        f"{t:g} s is outside the video ({known})", video.video_id, annotation_uid)
            return
        self.clips.append({
            "clip_id": clip_id(self.dataset, video.video_id, annotation_uid),
            "dataset": self.dataset,
            "video_id": video.video_id,
            "video_uri": str(video.path),
            "annotation_uid": annotation_uid,
            "narration": narration,
            "verb": verb,
            "object": obj,
            "instruction": instruction,
            "t_narration": t_narration,
            "t_start": max(0.0, t_start),
            "t_end": t_end,
            "bounds": "segment" if from_segment else "window",
            "fps": video.fps,
            "width": video.width,
            "height": video.height,
            "intrinsics": None if video.camera is None else {
                "fx": None, "fy": None, "cx": None, "cy": None, "model": video.camera.model,
                "params": list(video.camera.params)},
        })


def safe_join(root: Path, *names, file, record, field: str) -> Path:
    """`root / names[0] / names[1] / ...` for names read from annotations (ids, folder names, the parts of a
    relative path split on '/'): the one way an input name becomes a path. Each name must be one plain path
    component (text; not empty, '.' or '..'; no '/', '\\' or NUL), and the joined path, symlinks resolved, must lie
    under `root`. Raises UnsafePathError naming the `file`, `record` and `field` the name was read from."""
    for name in names:
        problem = _name_problem(name)
        if problem:
            shown = "/".join(map(str, names))
            raise UnsafePathError(file, record, field, f"unsafe path {shown!r}: {problem}")
    return require_inside(root, Path(root).joinpath(*names), file=file, record=record, field=field)


def _name_problem(name) -> str | None:
    if not isinstance(name, str):
        return f"expected a name, got {name!r}"
    if name == "":
        return "an empty path component (an absolute path, or a doubled or trailing '/')"
    if name in (".", ".."):
        return f"{name!r} is not a file or folder name"
    for char, shown in (("/", "'/'"), ("\\", "'\\'"), ("\0", "a NUL byte")):
        if char in name:
            return f"{shown} inside the name {name!r}"
    return None


def require_inside(root: Path, path: Path, *, file=None, record=None, field: str | None = None) -> Path:
    """`path`, once checked to lie under `root` with symlinks resolved (a dataset folder or file that is a symlink
    to elsewhere is refused like a '..'). Raises UnsafePathError naming `file` (default: `path` itself), `record`
    and `field`."""
    base, resolved = Path(root).resolve(), Path(path).resolve()
    if not resolved.is_relative_to(base):
        raise UnsafePathError(path if file is None else file, record, field,
                              f"{path} resolves to {resolved}, outside the source root {base}")
    return Path(path)


def file_fingerprint(path: Path, sample: int = 1 << 20) -> str:
    """Cheap content fingerprint of a large file: size plus the first and last MiB."""
    h = hashlib.sha1()
    try:
        size = path.stat().st_size
        h.update(str(size).encode())
        with open(path, "rb") as fh:
            h.update(fh.read(sample))
            if size > sample:
                fh.seek(max(sample, size - sample))
                h.update(fh.read(sample))
    except FileNotFoundError:
        h.update(b"missing")
    return h.hexdigest()[:16]


def video_fingerprint(path: Path, annotation_rows: list) -> str:
    """Changes when the video file or any of its annotation rows change: either makes its clips stale."""
    h = hashlib.sha1(file_fingerprint(path).encode())
    h.update(json.dumps(annotation_rows, sort_keys=True, default=str).encode())
    return h.hexdigest()[:16]


def load_json(path: Path, root: Path, expect: type = dict):
    """A JSON annotation file of the dataset at `root` whose top level is `expect` (a dict or a list): InputError
    naming the file when it is missing, not UTF-8, invalid, or of another shape."""
    require_inside(root, path)
    try:
        value = json.loads(path.read_bytes().decode("utf-8"))
    except FileNotFoundError as exc:
        raise InputError(path, None, None, "file not found: is --source pointing at the dataset root?") from exc
    except UnicodeDecodeError as exc:
        raise InputError(path, f"byte {exc.start}", None, f"not UTF-8 text: {exc.reason}") from exc
    except json.JSONDecodeError as exc:
        raise InputError(path, f"line {exc.lineno}", None, f"invalid JSON: {exc.msg}") from exc
    if not isinstance(value, expect):
        raise InputError(path, None, None, f"expected a JSON {'object' if expect is dict else 'array'} at the top "
                                           f"level, got {type(value).__name__}")
    return value


def as_float(value, file, record, field_name) -> float:
    """A number from an annotation field, or InputError naming file/record/field."""
    if isinstance(value, bool) or value is None:
        raise InputError(file, record, field_name, f"expected a number, got {value!r}")
    try:
        out = float(value)
    except (TypeError, ValueError) as exc:
        raise InputError(file, record, field_name, f"expected a number, got {value!r}") from exc
    if not math.isfinite(out):  # NaN, or JSON's 1e999 read as infinity
        raise InputError(file, record, field_name, f"expected a finite number, got {value!r}")
    return out


def as_bool(value, file, record, field_name) -> bool:
    """Booleans as the datasets write them: true/false, "0"/"1", 0/1."""
    if isinstance(value, bool):
        return value
    if value in (0, 1, "0", "1", "true", "false", "True", "False"):
        return str(value).lower() in ("1", "true")
    raise InputError(file, record, field_name, f"expected a boolean or '0'/'1', got {value!r}")


@dataclass(frozen=True)
class StreamInfo:
    """What the video container itself says (header only, nothing decoded)."""

    width: int = 0
    height: int = 0
    fps: float = 0.0
    duration: float | None = None  # seconds, when the container says
    problem: str | None = None  # set when the container cannot be read: the unit fails later, at decoding


def probe_video(path: Path) -> StreamInfo:
    import av

    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            rate = stream.average_rate or stream.guessed_rate
            if stream.duration is not None and stream.time_base is not None:
                duration = float(stream.duration * stream.time_base)
            else:
                duration = container.duration / 1e6 if container.duration else None  # microseconds
            return StreamInfo(stream.codec_context.width, stream.codec_context.height, float(rate or 0.0), duration)
    except (av.error.FFmpegError, IndexError, OSError) as exc:
        return StreamInfo(problem=f"unreadable video: {exc}")


STREAM_FPS_TOLERANCE = 0.01  # relative: 29.97 for 30 passes, 15 for 30 does not
ARIA_RGB_FPS = 30.0  # Project Aria's RGB rate in these datasets' recording profiles


def stream_fps(stream: StreamInfo, default: float) -> float:
    """The stream's own rate, for datasets whose annotations give none (the default only for unreadable files)."""
    return stream.fps if stream.problem is None and stream.fps > 0 else default


def check_stream(stream: StreamInfo, video: Path, file: Path, record: str, *, fps: tuple[str, float] | None = None,
                 size: tuple[str, int, int] | None = None) -> None:
    """Metadata that disagrees with the video's own stream would give silently wrong trajectories (twice the
    samples, intrinsics at the wrong scale): a MetadataMismatchError naming the metadata field and both values.
    `fps` = (field, value), `size` = (field, width, height)."""
    if stream.problem is not None:
        return
    if fps is not None and stream.fps > 0 and abs(fps[1] - stream.fps) > STREAM_FPS_TOLERANCE * stream.fps:
        raise MetadataMismatchError(file, record, fps[0], f"says {fps[1]:g} fps, the video {video} runs at "
                                                          f"{stream.fps:g} fps")
    if size is not None and (size[1], size[2]) != (stream.width, stream.height):
        raise MetadataMismatchError(file, record, size[0], f"says {size[1]}x{size[2]}, the video {video} is "
                                                           f"{stream.width}x{stream.height}")


def window(t: float) -> tuple[float, float]:
    return t - WINDOW_BEFORE_S, t + WINDOW_AFTER_S
