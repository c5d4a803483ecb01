"""Extraction accuracy through the real ingest path, against the synthetic corpus's ground truth.

For each configuration: adapters (list_candidates) -> plan_units -> extract_unit into a temporary lake; then the
lake's trajectories are joined to GT `actions` on clip_id, and the GT is re-expressed in the camera of the
trajectory's own start frame at its own timestamps (tasks/synth/truth.py, DESIGN.md "Synthetic corpus").

Figures per dataset and overall, on clean actions (GT `failures` empty) of the chosen videos:
- success: share of clean clips with status 'ok';
- position error (median / p90 over all frames after the start frame of the successful clean clips) against the
  material point and against the object origin; rotation error (geodesic, degrees);
- the rotation error by the object's size in the image at its action's start (GT visible pixels);
- camera-motion removal error (start_from_camera vs GT camera poses; translation mm, rotation deg), recorded from
  the same run by wrapping the ingest stage's `extract` (the trajectories table does not carry the poses);
- Ego4D: COLMAP focal length error (clips.intrinsics fx vs GT videos.fx) per video;
- windows (stage 1's bounds, the clips row's t_start / t_end: refined around a narration time, or the dataset's
  segment) against the GT action's [t_start, t_end], over every clean clip whatever its extraction status:
  coverage = |window & true| / |true|; share of clips with coverage >= 90 %, median coverage, and clips whose
  window overlaps another GT action of the same video (a neighbour's motion included). `--windows-only` runs
  stage 1 alone (decode + bounds, no COLMAP, no extraction) for every config given.

    MUJOCO_GL=egl .venv/bin/python bench/extract_accuracy.py --corpus /tmp/corpus512 --videos 3
    MUJOCO_GL=egl .venv/bin/python bench/extract_accuracy.py --clips 6 --fisheye-size 512   # generates one
    .venv/bin/python bench/extract_accuracy.py --corpus C --windows-only --configs window-v1,default,motion-v1,motion
    # a corpus whose actions are under a second apart (generate(..., action_spacing=0.3)):
    MUJOCO_GL=egl .venv/bin/python bench/extract_accuracy.py --clips 9 --action-spacing 0.3 --windows-only

Exits non-zero when the run breaks: an adapter fails, or a unit fails without a corrupted video in it.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from corpus_units import extract_units  # noqa: E402  (bench/, the script's folder)
from egolake.lake import Lake  # noqa: E402
from tasks.adapters import list_candidates  # noqa: E402
from tasks.extract.action import NarrationBoundsParams  # noqa: E402
from tasks.extract.backends import ExtractConfig, HandLabelParams, LeadInParams, PipelineParams  # noqa: E402
from tasks.extract.camera_motion import ColoredICPParams  # noqa: E402
from tasks.extract.photometric import PhotometricParams  # noqa: E402
from tasks.extract.segment import MotionSegmenterParams  # noqa: E402
from tasks.extract.pipeline import surface_centroid  # noqa: E402
from tasks.extract.surface import SurfaceBridgeParams, SurfaceICPParams  # noqa: E402
from tasks.extract.track import KLTParams  # noqa: E402
from tasks.ingest import unit as ingest_unit  # noqa: E402
from tasks.ingest.plan import plan_units  # noqa: E402
from tasks.ingest.unit import IngestConfig  # noqa: E402
from tasks.synth.truth import RATIO_MIN_DEG, CorpusTruth, camera_errors, trajectory_errors  # noqa: E402

DATASETS = ("ego4d", "egoexo4d", "hdepic", "nymeria")
ARIA = ("egoexo4d", "hdepic", "nymeria")
CONFIGS = {
    "default": ExtractConfig(camera_motion="colored-icp"),
    # what `egolake ingest` runs: the dataset's camera poses where it ships them (slam), colored ICP elsewhere
    "auto": ExtractConfig(camera_motion="auto"),
    "motion": ExtractConfig(segmenter="motion", camera_motion="colored-icp"),
    # mask-free before session 28: the start region's completion by pair flows only, not again by the tracked motion
    "motion-v4": ExtractConfig(segmenter="motion", camera_motion="colored-icp",
                               motion=MotionSegmenterParams(tracked_completion_frames=0)),
    # the same with the sidecars' hand labels, as every mask-free row was measured until session 23
    "motion-hands": ExtractConfig(segmenter="motion", camera_motion="colored-icp",
                                  hand_labels=HandLabelParams(enabled=True)),
    # mask-free without the lead-in frames (the default before session 24): the arm holding the object is in its region
    "motion-no-lead-in": ExtractConfig(segmenter="motion", camera_motion="colored-icp",
                                       lead_in=LeadInParams(enabled=False)),
    # the original's rule with a start mask alone: drop a clip when a frame keeps under half of the start points
    "motion-original": ExtractConfig(segmenter="motion", camera_motion="colored-icp",
                                     pipeline=PipelineParams(chain_start_mask=False)),
    "slam": ExtractConfig(camera_motion="slam"),
    # colored ICP on every frame, the default before the tracked background fit decided alone where it can
    "icp-every-frame": ExtractConfig(camera_motion="colored-icp", colored_icp=ColoredICPParams(icp_below_inliers=0)),
    # stage 4's tracked fit refined on the object's own surface (tasks/extract/surface.py)
    "surface": ExtractConfig(camera_motion="colored-icp", surface_icp=SurfaceICPParams(enabled=True)),
    # stage 4's tracked fit refined by photometric alignment of the object's own pixels (tasks/extract/photometric.py)
    "photometric": ExtractConfig(camera_motion="colored-icp", photometric=PhotometricParams(enabled=True)),
    # the same also on the masks the motion segmenter predicts from the tracked fit (`predicted_masks`)
    "motion-photometric": ExtractConfig(segmenter="motion", camera_motion="colored-icp",
                                        photometric=PhotometricParams(enabled=True, predicted_masks=True)),
    "photometric-flat": ExtractConfig(camera_motion="colored-icp",
                                      photometric=PhotometricParams(enabled=True, shading=False)),
    "motion-surface": ExtractConfig(segmenter="motion", camera_motion="colored-icp",
                                    surface_icp=SurfaceICPParams(enabled=True)),
    # `auto` before stage 4 bridged lost tracks by the object's surface and clips started at the object's first sight
    "auto-v1": ExtractConfig(camera_motion="auto", surface_bridge=SurfaceBridgeParams(enabled=False),
                             pipeline=PipelineParams(max_first_sight_fraction=0.0)),
    # `auto` before the hand that hides the object carried it across the gap (docs/extraction.md, `surface_bridge`)
    "no-carry": ExtractConfig(camera_motion="auto", surface_bridge=SurfaceBridgeParams(hand_carry=False)),
    # `auto` before session 30: the hand carries only where it hides most of the object, not its sliver beside it
    "carry-under": ExtractConfig(camera_motion="auto", surface_bridge=SurfaceBridgeParams(held_within_m=0.0)),
    # more frames bridged by the surface, worse ones among them (docs/extraction.md, `surface_bridge`)
    "bridge-loose": ExtractConfig(camera_motion="auto", surface_bridge=SurfaceBridgeParams(min_fitness=0.3)),
    # the tracking of session 7: 15 px KLT windows, object points as dense as the 800-point cap allows
    "klt-15-dense": ExtractConfig(camera_motion="colored-icp", klt=KLTParams(window_px=15),
                                  pipeline=PipelineParams(object_point_spacing_px=1)),
    # stage 1 before issue 18's window study: the oracle masks' motion measured by their eroded interior's flow,
    # from the first to the last active step of the window
    "window-v1": ExtractConfig(camera_motion="colored-icp", narration_bounds=NarrationBoundsParams(
        mask_summary="interior", max_pause_s=float("inf"), split_at_neighbours=False)),
    # session 9's windows: the span around the narration time, not yet split halfway to the neighbours
    "window-v2": ExtractConfig(camera_motion="colored-icp",
                               narration_bounds=NarrationBoundsParams(split_at_neighbours=False)),
    # the same mask-free: trimmed by the image's motion, first to last active step of the window
    "motion-v2": ExtractConfig(segmenter="motion", camera_motion="colored-icp", narration_bounds=NarrationBoundsParams(
        split_at_neighbours=False, image_motion_trim=True)),
    # mask-free with the span around the narration time (the default keeps first-to-last there)
    "motion-pause": ExtractConfig(segmenter="motion", camera_motion="colored-icp",
                                  narration_bounds=NarrationBoundsParams(mask_free_max_pause_s=0.6,
                                                                         image_motion_trim=True)),
}


class Recorder:
    """Wraps the ingest stage's `extract` to keep each clip's camera motion and stage timings, and where its start
    region's material point is (failed clips too): (start time, the point in that frame's camera, None without
    depth on the region)."""

    def __init__(self):
        self.camera: dict[str, np.ndarray] = {}
        self.timings: dict[str, dict[str, float]] = {}
        self.frames: dict[str, int] = {}
        self.start_points: dict[str, tuple[float, np.ndarray | None]] = {}
        self._real = ingest_unit.extract

    def __enter__(self):
        def recording(clip, backends):
            segmenter = backends.segmenter
            segment = segmenter.segment

            def recorded(start_clip, depth):
                mask = np.asarray(segment(start_clip, depth), dtype=bool)
                self.start_points[clip.clip_id] = (float(start_clip.timestamps[0]),
                                                   surface_centroid(mask, depth[0], start_clip))
                return mask

            segmenter.segment = recorded
            try:
                extraction = self._real(clip, backends)
            finally:
                del segmenter.segment
            self.camera[clip.clip_id] = extraction.start_from_camera
            self.timings[clip.clip_id] = extraction.timings
            self.frames[clip.clip_id] = clip.num_frames
            return extraction

        ingest_unit.extract = recording
        return self

    def __exit__(self, *exc):
        ingest_unit.extract = self._real


def run_ingest(corpus: Path, dataset: str, config: ExtractConfig, lake_root: Path, max_videos: int,
               num_shards: int) -> tuple[Lake, Recorder, float, int, list[str]]:
    """The chosen videos ingested into a lake of their own; also the unit failures no corrupted video explains."""
    candidates = list_candidates(dataset, corpus / dataset)
    chosen = sorted(candidates.videos)[:max_videos]
    videos = {v: candidates.videos[v] for v in chosen}
    clips = [c for c in candidates.clips if c["video_id"] in videos]
    lake = Lake(str(lake_root))
    units = plan_units(lake, dataset, {v: s.fingerprint for v, s in videos.items()}, num_shards)
    started = time.perf_counter()
    with Recorder() as recorder:
        broken = extract_units(lake, corpus, dataset, units, clips, videos, IngestConfig(extract=config))
    return lake, recorder, time.perf_counter() - started, len(clips), broken


COVERAGE_OK = 0.9  # issue 18: a window covers >= 90 % of the true motion span in >= 90 % of clips


def window_scores(truth: CorpusTruth, clips: list[dict]) -> list[dict]:
    """Per clean clip: its window (clips row t_start / t_end) against its GT action's [t_start, t_end]: `coverage`
    (|window & true| / |true|), `late` / `early` (s the window starts after / ends before the true span; negative:
    it holds more), `neighbour_s` (the longest overlap with another GT action of the same video; > 0: a neighbour's
    motion is in the window)."""
    actions_of = defaultdict(dict)
    for action in truth.actions.values():  # one row per annotation (Ego4D: per pass), one action per index
        actions_of[action["video_id"]][action["action_index"]] = action
    out = []
    for clip in clips:
        if not truth.is_clean(clip["clip_id"]):
            continue
        action = truth.actions[clip["clip_id"]]
        lo, hi = float(clip["t_start"]), float(clip["t_end"])
        t0, t1 = float(action["t_start"]), float(action["t_end"])
        neighbour = max((min(hi, o["t_end"]) - max(lo, o["t_start"]) for k, o in actions_of[action["video_id"]].items()
                         if k != action["action_index"]), default=0.0)
        out.append({"clip_id": clip["clip_id"], "object": action["object"], "bounds": clip.get("bounds"),
                    "coverage": max(0.0, min(hi, t1) - max(lo, t0)) / (t1 - t0), "late": lo - t0, "early": t1 - hi,
                    "neighbour_s": max(0.0, neighbour), "window": (lo, hi), "true": (t0, t1)})
    return out


def window_line(name: str, scores: list[dict]) -> str:
    if not scores:
        return f"| {name:<9} | 0 | - | - | - | - |"
    coverage = np.array([s["coverage"] for s in scores])
    neighbours = [s["neighbour_s"] for s in scores if s["neighbour_s"] > 0]
    late, early = max(s["late"] for s in scores), max(s["early"] for s in scores)
    return (f"| {name:<9} | {len(scores):3d} | {int((coverage >= COVERAGE_OK).sum()):3d} "
            f"({100 * np.mean(coverage >= COVERAGE_OK):3.0f}%) | {100 * np.median(coverage):5.1f}% / "
            f"{100 * coverage.min():5.1f}% | {len(neighbours):2d}" + (f" (max {max(neighbours):.2f} s)" if neighbours else "")
            + f" | {late:+.2f} / {early:+.2f} |")


WINDOW_HEADER = ("| dataset   | clips | coverage >= 90 % | coverage median / min | with a neighbour | latest start / "
                 "earliest end s |\n|---|---|---|---|---|---|")


def window_clip_line(score: dict) -> str:
    (lo, hi), (t0, t1) = score["window"], score["true"]
    return (f"{score['clip_id'][:8]} {score['object']:<12} window {lo:6.2f}-{hi:6.2f} true {t0:6.2f}-{t1:6.2f} "
            f"coverage {100 * score['coverage']:5.1f}%" + (f" NEIGHBOUR {score['neighbour_s']:.2f} s"
                                                          if score["neighbour_s"] > 0 else ""))


def refine_only(corpus: Path, dataset: str, config: ExtractConfig, max_videos: int, target_fps: float = 15.0
                ) -> list[dict]:
    """Stage 1 alone, as the ingest path runs it (the same decoding, masks and bounds backend): the clips rows with
    the refined bounds, without COLMAP or extraction (the intrinsics are a placeholder: bounds do not use them)."""
    from tasks.camera.pinhole import Intrinsics
    from tasks.extract.action import build_action
    from tasks.video.decode import open_video

    candidates = list_candidates(dataset, corpus / dataset)
    action = build_action(config)
    rows = []
    for video_id in sorted(candidates.videos)[:max_videos]:
        video = candidates.videos[video_id]
        if video.unreadable:
            continue
        shared = ingest_unit.VideoClips(video, target_fps, Intrinsics(1.0, 1.0, 0.0, 0.0),
                                        object_masks=config.reads_object_masks,
                                        hand_labels=config.reads_hand_labels)
        try:
            clips = [c for c in candidates.clips if c["video_id"] == video_id]
            neighbours = ingest_unit.narration_neighbours(clips)
            with open_video(video.path, video.fps) as windows:
                for clip in sorted(clips, key=lambda c: c["t_start"]):
                    clip_in = shared.clip_input(windows, clip, None)
                    rows.append(ingest_unit._refine_bounds(action, clip_in, clip, neighbours[clip["clip_id"]])[1])
        except Exception as exc:  # noqa: BLE001 - a corrupted video: its clips have no window
            print(f"  {dataset} {video_id[:8]}: {type(exc).__name__}: {str(exc)[:80]}")
    return rows


def evaluate(corpus: Path, dataset: str, lake: Lake, recorder: Recorder) -> dict:
    truth = CorpusTruth(corpus, dataset)
    trajectories = lake.read_table("trajectories", dataset=dataset).to_pylist()
    clips = {r["clip_id"]: r for r in lake.read_table("clips", dataset=dataset).to_pylist()}
    out = defaultdict(list)
    out["windows"] = window_scores(truth, list(clips.values()))
    errors = defaultdict(int)
    for row in trajectories:
        if not truth.is_clean(row["clip_id"]):
            continue
        action = truth.actions[row["clip_id"]]
        out["clean"].append(row["clip_id"])
        in_sight = truth.in_sight(row["clip_id"])
        if not in_sight:
            out["never_in_sight"].append(row["clip_id"])
        if row["status"] != "ok":
            errors[row["error"].split(":")[0]] += 1
            hidden = "" if in_sight else " (never in sight)"
            out["clip_lines"].append(f"{row['clip_id'][:8]} {action['object']:<12} failed{hidden}  "
                                     f"{row['error'][:90]}")
            continue
        out["ok"].append(row["clip_id"])
        gt = truth.reexpress(row)
        e = trajectory_errors(gt, row["positions"], row["quaternions"])
        for key in ("position_m", "origin_m", "rotation_deg"):
            out[key].append(e[key][1:])
        out[f"ratio {action['object']}"].append(e["rotation_ratio"][1:])
        out[f"size {size_class(action['start_visible_pixels'])}"].append(e["rotation_deg"][1:])
        out["clip_lines"].append(f"{row['clip_id'][:8]} {action['object']:<12} ok      position "
                                 f"{1000 * np.nanmedian(e['position_m'][1:]):6.1f} mm, rotation "
                                 f"{np.nanmedian(e['rotation_deg'][1:]):5.1f} deg median")
        if row["clip_id"] in recorder.camera:
            c = camera_errors(gt, recorder.camera[row["clip_id"]])
            out["camera_m"].append(c["translation_m"][1:])
            out["camera_deg"].append(c["rotation_deg"][1:])
    if dataset == "ego4d":
        for clip_id, clip in clips.items():
            k = clip.get("intrinsics") or {}
            v = truth.videos.get(clip["video_id"])
            if v is not None and k.get("fx"):
                out["focal"].append((clip["video_id"], k["fx"], v["fx"]))
    for clip_id, (t0, point) in recorder.start_points.items():
        if truth.is_clean(clip_id):
            true_point = truth.start_point(clip_id, t0)
            if true_point is not None:
                out["start_offset_m"].append(np.inf if point is None else float(np.linalg.norm(point - true_point)))
    out["errors"] = dict(errors)
    return out


START_NEAR_M = 0.03  # a start region whose material point is this near the object's is on it


def start_line(name: str, result: dict) -> str:
    """How far the start regions' material points lie from the object's (every clean clip segmented, failed ones
    too): a region on the background or the arm is decimetres off."""
    offsets = np.array(result["start_offset_m"])
    if not len(offsets):
        return f"| {name:<9} | 0 | - | - |"
    finite = offsets[np.isfinite(offsets)]
    median = f"{1000 * np.median(finite):.1f}" if len(finite) else "-"
    return (f"| {name:<9} | {len(offsets):3d} | {int((offsets <= START_NEAR_M).sum()):3d} "
            f"({100 * np.mean(offsets <= START_NEAR_M):3.0f}%) | {median} |")


START_HEADER = (f"| dataset   | segmented | within {100 * START_NEAR_M:.0f} cm | offset median mm |\n"
                "|---|---|---|---|")


def _stats(values: list[np.ndarray], scale: float) -> tuple[float, float]:
    if not values:
        return float("nan"), float("nan")
    flat = np.concatenate([np.atleast_1d(v) for v in values]) * scale
    flat = flat[np.isfinite(flat)]
    if not len(flat):
        return float("nan"), float("nan")
    return float(np.median(flat)), float(np.percentile(flat, 90))


def summary_line(name: str, result: dict) -> str:
    clean, ok = len(result["clean"]), len(result["ok"])
    pos, origin, rot = (_stats(result["position_m"], 1000), _stats(result["origin_m"], 1000),
                        _stats(result["rotation_deg"], 1))
    cam_t, cam_r = _stats(result["camera_m"], 1000), _stats(result["camera_deg"], 1)
    rate = f"{ok}/{clean} ({100 * ok / clean:.0f}%)" if clean else "0/0"
    return (f"| {name:<9} | {rate:>11} | {pos[0]:6.1f} / {pos[1]:6.1f} | {origin[0]:6.1f} / {origin[1]:6.1f} | "
            f"{rot[0]:5.2f} / {rot[1]:6.2f} | {cam_t[0]:5.2f} / {cam_t[1]:5.2f} | {cam_r[0]:5.3f} / {cam_r[1]:5.3f} |")


SIZE_CLASSES = ((100, "< 10 px"), (400, "10-20 px"), (1600, "20-40 px"), (None, ">= 40 px"))


def size_class(visible_pixels: int) -> str:
    """The object's size in the image at its action's start, as the side of a square of its visible pixels: the
    issue's goals are set for objects 20-60 px across, and a rotation of a few pixels' object is not observable."""
    return next(name for bound, name in SIZE_CLASSES if bound is None or visible_pixels < bound)


def size_line(result: dict) -> str:
    """Rotation error median / p90 and clips per object size class."""
    parts = []
    for _, name in SIZE_CLASSES:
        values = result.get(f"size {name}", [])
        if values:
            median, p90 = _stats(values, 1)
            parts.append(f"{name}: {median:.2f} / {p90:.2f} deg ({len(values)} clips)")
    return "  rotation median / p90 by object size at the start (side of its visible pixels' square): " + \
        "; ".join(parts)


def ratio_line(result: dict) -> str:
    """Median estimated / true rotation angle per object class over frames turned >= RATIO_MIN_DEG."""
    parts = []
    for key in sorted(k for k in result if k.startswith("ratio ")):
        ratio, _ = _stats(result[key], 1)
        if np.isfinite(ratio):
            parts.append(f"{key[len('ratio '):]} {ratio:.2f}")
    everything, _ = _stats([v for k, vs in result.items() if k.startswith("ratio ") for v in vs], 1)
    return (f"  rotation angle estimated / true (median, frames turned >= {RATIO_MIN_DEG:.0f} deg): all "
            f"{everything:.2f}; " + ", ".join(parts))


HEADER = ("| dataset   | ok / clean  | pos mm med / p90 | origin mm med / p90 | rot deg med / p90 | "
          "cam mm med / p90 | cam deg med / p90 |\n|---|---|---|---|---|---|---|")


def merge(results: list[dict]) -> dict:
    merged = defaultdict(list)
    for r in results:
        for key, value in r.items():
            if isinstance(value, list):
                merged[key] += value
    return merged


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--corpus", type=Path, help="an existing corpus (DIR/<dataset>, DIR/ground_truth/<dataset>)")
    ap.add_argument("--datasets", default=",".join(DATASETS))
    ap.add_argument("--configs", default="default,motion,slam",
                    help="of: " + ", ".join(CONFIGS) + " (slam runs on the Aria datasets only)")
    ap.add_argument("--videos", type=int, default=3, help="videos per dataset (keep it modest on 2 cores)")
    ap.add_argument("--per-clip", action="store_true", help="one line per clean clip: object, status, errors")
    ap.add_argument("--num-shards", type=int, default=2)
    ap.add_argument("--clips", type=int, default=6, help="when generating: actions per dataset")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--fisheye-size", type=int, default=512)
    ap.add_argument("--pinhole-size", default="480x360")
    ap.add_argument("--action-spacing", type=float, default=1.0,
                    help="when generating: < 1 puts actions closer together (0.3: under a second apart)")
    ap.add_argument("--windows-only", action="store_true",
                    help="stage 1 alone: score the refined windows, no extraction (fast)")
    args = ap.parse_args(argv)
    datasets = [d for d in args.datasets.split(",") if d]

    with tempfile.TemporaryDirectory(prefix="extract-accuracy-") as tmp:
        corpus = args.corpus
        if corpus is None:
            from tasks.synth import generate

            corpus = Path(tmp) / "corpus"
            width, height = (int(x) for x in args.pinhole_size.split("x"))
            started = time.perf_counter()
            for dataset in datasets:
                generate(dataset, str(corpus), clips=args.clips, seed=args.seed, fisheye_size=args.fisheye_size,
                         pinhole_size=(width, height), trajectory_hz=200, progress=False,
                         action_spacing=args.action_spacing)
            print(f"generated {corpus} in {time.perf_counter() - started:.0f} s")
        print(f"corpus {corpus}: {args.videos} videos per dataset; GT re-expressed at each trajectory's start frame")
        broken = []
        for config_name in args.configs.split(","):
            config = CONFIGS[config_name]
            names = [d for d in datasets if config_name != "slam" or d in ARIA]
            if args.windows_only:
                print(f"\n### {config_name} windows: segmenter={config.segmenter} "
                      f"narration_bounds={config.narration_bounds}\n{WINDOW_HEADER}")
                scores = {d: window_scores(CorpusTruth(corpus, d), refine_only(corpus, d, config, args.videos))
                          for d in names}
                for dataset in names:
                    print(window_line(dataset, scores[dataset]))
                print(window_line("overall", [s for d in names for s in scores[d]]))
                if args.per_clip:
                    for dataset in names:
                        for score in scores[dataset]:
                            print(f"  {dataset} {window_clip_line(score)}")
                continue
            results, speed = {}, []
            for dataset in list(names):
                try:
                    lake, recorder, seconds, num_clips, failed_units = run_ingest(
                        corpus, dataset, config, Path(tmp) / config_name / dataset, args.videos, args.num_shards)
                except Exception as exc:  # noqa: BLE001 - e.g. an adapter failing: report, measure the rest, fail
                    broken.append(f"{config_name} {dataset}: ingest failed: {type(exc).__name__}: {exc}")
                    print(f"  {broken[-1]}")
                    names.remove(dataset)
                    continue
                broken += [f"{config_name} {dataset}: {message}" for message in failed_units]
                results[dataset] = evaluate(corpus, dataset, lake, recorder)
                stage = defaultdict(float)
                for timing in recorder.timings.values():
                    for key, value in timing.items():
                        stage[key] += value
                speed.append((dataset, num_clips, sum(recorder.frames.values()), seconds, dict(stage)))
            print(f"\n### {config_name}: segmenter={config.segmenter} depth={config.depth} tracker={config.tracker} "
                  f"camera_motion={config.camera_motion}\n{HEADER}")
            for dataset in names:
                print(summary_line(dataset, results[dataset]))
            overall = merge(list(results.values()))
            print(summary_line("overall", overall))
            print(ratio_line(overall))
            print(size_line(overall))
            print(f"  windows (stage 1 bounds vs GT [t_start, t_end], all clean clips):\n{WINDOW_HEADER}")
            for dataset in names:
                print(window_line(dataset, results[dataset]["windows"]))
            print(window_line("overall", overall["windows"]))
            print(f"  start regions (their material point vs the object's, at the start frame):\n{START_HEADER}")
            for dataset in names:
                print(start_line(dataset, results[dataset]))
            print(start_line("overall", overall))
            for dataset in names:
                if results[dataset]["errors"]:
                    print(f"  {dataset} failures: {results[dataset]['errors']}")
                if args.per_clip:
                    for line in results[dataset]["clip_lines"]:
                        print(f"  {dataset} {line}")
                    for score in results[dataset]["windows"]:
                        print(f"  {dataset} {window_clip_line(score)}")
            for dataset, num_clips, frames, seconds, stage in speed:
                stages = ", ".join(f"{k} {v:.1f}" for k, v in stage.items())
                print(f"  speed {dataset}: {num_clips} clips in {seconds:.0f} s (ingest incl. decode/COLMAP), "
                      f"{frames} extracted frames; extract stages s: {stages}")
            if "ego4d" in results and results["ego4d"]["focal"]:
                per_video = {v: (est, gt) for v, est, gt in results["ego4d"]["focal"]}
                rel = [abs(est - gt) / gt * 100 for est, gt in per_video.values()]
                print("  ego4d COLMAP focal: " + ", ".join(f"{v[:8]} est {est:.1f} gt {gt:.1f} px"
                                                           for v, (est, gt) in per_video.items())
                      + f"; median |error| {np.median(rel):.2f}%, max {np.max(rel):.2f}%")
    for message in broken:
        print(f"broken: {message}", file=sys.stderr)
    return 1 if broken else 0


if __name__ == "__main__":
    raise SystemExit(main())
