"""Aria calibrations at the video's resolution: the real MPS online calibration (camera-rgb at the 2880x2880
sensor) rescaled to the decoded frames and turned to the MP4 orientation, against projectaria-tools' own
`CameraCalibration.rescale` + `rotate_camera_calib_cw90deg`; a broken calibration fails its unit, not a reject."""
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from egolake.errors import InputError
from tasks.adapters import aria, list_candidates
from tasks.camera import fisheye624

# real files, in every checkout and in CI: a missing fixture is a failure, never a skip
FIXTURES = Path(__file__).resolve().parents[1].parent / "shared" / "fixtures" / "aria"
ONLINE_CALIBRATION = FIXTURES / "online_calibration.jsonl"


def _theirs(size: int):
    """projectaria-tools' camera-rgb of the fixture's first line, rescaled to `size` and rotated to the MP4."""
    from projectaria_tools.core import calibration, mps

    native = mps.read_online_calibration(str(ONLINE_CALIBRATION))[0].get_camera_calib(aria.RGB_LABEL)
    assert list(native.get_image_size()) == [aria.MPS_RGB_SIZE] * 2
    scaled = native.rescale(np.array([size, size]), size / aria.MPS_RGB_SIZE)
    return calibration.rotate_camera_calib_cw90deg(scaled)


@pytest.mark.parametrize("size", [1408, 448, 320])
def test_rescaled_and_rotated_calibration_matches_projectaria_tools_over_the_whole_image(size):
    theirs = _theirs(size)
    camera = aria.upright_camera(aria.read_mps_rgb_calibration(ONLINE_CALIBRATION), size, size, Path("video.mp4"))
    assert (camera.model, camera.width, camera.height) == ("fisheye624", size, size)
    # every pixel of the image inside the lens' valid circle: unproject with projectaria-tools, project with ours
    step = max(1, size // 64)
    u, v = np.meshgrid(np.arange(0, size, step, dtype=np.float64), np.arange(0, size, step, dtype=np.float64))
    pixels = np.stack([u.ravel(), v.ravel()], 1)
    rays = [theirs.unproject(p) for p in pixels]
    inside = np.array([r is not None for r in rays])
    assert inside.mean() > 0.6, "most of the square image lies inside the valid radius"
    rays = np.stack([r for r in rays if r is not None])
    ours = fisheye624.project(rays, camera.params)
    assert np.abs(ours - pixels[inside]).max() < 0.01
    np.testing.assert_allclose(camera.params, theirs.get_projection_params(), atol=1e-9)


def test_the_real_file_describes_the_2880_sensor_and_1408_frames_get_half_the_focal_length():
    calibration = aria.read_mps_rgb_calibration(ONLINE_CALIBRATION)
    assert calibration.size == 2880 and calibration.params[:3] == pytest.approx((1220.019, 1461.091, 1447.087),
                                                                                abs=1e-3)
    camera = aria.upright_camera(calibration, 1408, 1408, Path("video.mp4"))
    f, cx, cy = camera.params[:3]
    assert f == pytest.approx(1220.019 * 1408 / 2880, abs=1e-3)
    # the MP4 is the sensor turned clockwise: its centre is (W - 1 - cy_sensor, cx_sensor) at 1408
    assert (cx, cy) == pytest.approx((1407 - ((1447.087 + 0.5) * 1408 / 2880 - 0.5),
                                      (1461.091 + 0.5) * 1408 / 2880 - 0.5), abs=1e-3)


def test_non_square_frames_are_refused_naming_the_video():
    with pytest.raises(InputError, match=r"video.mp4: Aria RGB frames are square, these are 640x480"):
        aria.upright_camera(aria.read_mps_rgb_calibration(ONLINE_CALIBRATION), 640, 480, Path("video.mp4"))


def _first_line_with(path: Path, edit) -> None:
    lines = path.read_text().splitlines()
    record = json.loads(lines[0])
    edit(next(c for c in record["CameraCalibrations"] if c["Label"] == "camera-rgb"))
    path.write_text("\n".join([json.dumps(record), *lines[1:]]) + "\n")


@pytest.mark.parametrize("edit, field, problem", [
    (lambda cam: cam["Projection"].update(Params=[1.0, 2.0]), "CameraCalibrations[camera-rgb].Projection",
     "expected FisheyeRadTanThinPrism with 15 params"),
    (lambda cam: cam["Projection"]["Params"].__setitem__(4, "x"), "CameraCalibrations[camera-rgb].Projection.Params",
     "expected 15 finite numbers"),
    (lambda cam: cam.pop("T_Device_Camera"), "CameraCalibrations[camera-rgb].T_Device_Camera",
     "expected Translation and UnitQuaternion"),
])
def test_a_broken_calibration_is_named_by_file_line_and_field(tmp_path, edit, field, problem):
    path = tmp_path / "online_calibration.jsonl"
    shutil.copy(ONLINE_CALIBRATION, path)
    path.chmod(0o644)
    _first_line_with(path, edit)
    with pytest.raises(InputError) as info:
        aria.read_mps_rgb_calibration(path)
    assert (info.value.file, info.value.record, info.value.field) == (str(path), "line 1", field)
    assert problem in info.value.problem


def test_a_broken_calibration_fails_its_unit_in_the_ledger_and_a_rerun_after_repair_succeeds(small_corpus, tmp_path,
                                                                                          lake):
    from tasks.extract.backends import ExtractConfig
    from tasks.ingest.plan import failed_units
    from tasks.ingest.stage import plan_dataset, replan_failed, rerun_items
    from tasks.ingest.unit import IngestConfig, extract_unit

    root = tmp_path / "nymeria"
    shutil.copytree(small_corpus / "nymeria", root)
    path = sorted(root.glob("*/recording_head/mps/slam/online_calibration.jsonl"))[0]
    good = path.read_text()
    path.write_text("{not json\n" + good)
    config = IngestConfig(extract=ExtractConfig(camera_motion="slam"))
    run = lake.start_run("ingest", {"sources": {"nymeria": str(root)}})
    plan = plan_dataset(lake, "nymeria", root, 1, run_id=run)
    assert not [r for r in lake.read_table("rejects").to_pylist() if r["video_id"] == path.parents[3].name], \
        "a repairable file is no reject"
    (unit,) = plan.units
    with pytest.raises(InputError, match=rf"{path}, record line 1: invalid JSON"):
        extract_unit(lake, unit, plan.clips, plan.videos, config, run_id=run)
    lake.finish_run(run, "failed", 1, 1, 0)
    (failed,) = failed_units(lake)
    assert failed["error_type"] == "InputError" and f"{path}, record line 1: invalid JSON" in failed["error_message"]

    path.write_text(good)  # repaired: rerun-failed's plan reruns exactly that unit, and it commits
    rerun = lake.start_run("rerun-failed", {})
    (again,) = replan_failed(lake, rerun_items(lake), rerun).values()
    (redo,) = again.units
    assert (redo.shard, redo.part) == (unit.shard, unit.part)
    done = extract_unit(lake, redo, again.clips, again.videos, config, run_id=rerun)
    assert done["clips"] == len(plan.clips) > 0 and failed_units(lake) == []


def test_the_synthetic_corpus_writes_calibrations_at_the_2880_sensor_scale(small_corpus):
    for dataset in ("egoexo4d", "hdepic", "nymeria"):
        (path, *_) = sorted((small_corpus / dataset).rglob("online_calibration.jsonl"))
        cam = next(c for c in json.loads(path.read_text().splitlines()[0])["CameraCalibrations"]
                   if c["Label"] == "camera-rgb")
        assert cam["Projection"]["Params"][0] == pytest.approx(1220.019, abs=1e-3), dataset
        found = list_candidates(dataset, small_corpus / dataset)
        focals = [v.camera.params[0] for v in found.videos.values()]
        assert focals and focals == pytest.approx([1220.019 * 160 / 2880] * len(focals), abs=1e-3), dataset


def _downscale(src: Path, dst: Path, size: int) -> None:
    """An MP4 of `src`'s frames resized to size x size, as Ego-Exo4D's downscaled/448/ variants are."""
    import av
    import cv2

    dst.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(src)) as inp, av.open(str(dst), "w") as out:
        stream_in = inp.streams.video[0]
        stream = out.add_stream("mpeg4", rate=stream_in.average_rate)
        stream.width = stream.height = size
        stream.pix_fmt = "yuv420p"
        for frame in inp.decode(stream_in):
            image = cv2.resize(frame.to_ndarray(format="rgb24"), (size, size), interpolation=cv2.INTER_AREA)
            out.mux(stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")))
        out.mux(stream.encode(None))


def test_egoexo4d_downscaled_448_variant_gets_the_calibration_at_448(small_corpus, tmp_path):
    from conftest import ground_truth

    root = tmp_path / "egoexo4d"
    shutil.copytree(small_corpus / "egoexo4d", root)
    full = list_candidates("egoexo4d", root)
    for video in full.videos.values():
        _downscale(video.path, video.path.parent / "downscaled" / "448" / video.path.name, 448)
    found = list_candidates("egoexo4d", root, {"resolution": "448"})
    assert found.rejects == [] and len(found.clips) == len(full.clips)
    truth = ground_truth(small_corpus, "egoexo4d", "videos").set_index("video_id")
    rays = np.array([[0.2, -0.1, 1.0], [-0.5, 0.4, 1.0], [0.0, 0.0, 1.0]])
    for take, video in found.videos.items():
        assert video.path.parts[-3:] == ("downscaled", "448", full.videos[take].path.name)
        assert (video.width, video.height) == (448, 448) and video.camera.width == 448
        # the same lens on a 448 image: the 160 px ground-truth camera's pixels, scaled about the -0.5 image edge
        at_160 = fisheye624.project(rays, truth.loc[take].params)
        np.testing.assert_allclose(fisheye624.project(rays, video.camera.params), (at_160 + 0.5) * 448 / 160 - 0.5,
                                   atol=1e-9)
    (take, video) = next(iter(found.videos.items()))
    assert full.videos[take].camera.params[0] == pytest.approx(1220.019 * 160 / 2880, abs=1e-3)
    assert video.camera.params[0] == pytest.approx(1220.019 * 448 / 2880, abs=1e-3)
