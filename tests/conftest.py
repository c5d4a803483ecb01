import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
os.environ.setdefault("DO_NOT_TRACK", "1")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
# as egolake/cli.py does for each egolake process, before Prefect reads its settings: a patient ephemeral-server
# start (a loaded machine misses the default 20 s) and a database of this process's own, so that parallel workers
# and the egolake processes they start never share one SQLite file
os.environ.setdefault("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", "180")
if os.environ.get("PYTEST_XDIST_WORKER_COUNT"):
    # the workers share the cores: thread pools sized to every core oversubscribe them (torch's OpenMP threads,
    # spinning on cores the other worker holds, ran one test 4x slower)
    workers = int(os.environ["PYTEST_XDIST_WORKER_COUNT"])
    os.environ.setdefault("OMP_NUM_THREADS", str(max(1, (os.cpu_count() or 1) // workers)))

import pytest  # noqa: E402

from egolake.cli import use_private_prefect_db  # noqa: E402

use_private_prefect_db()


@pytest.fixture
def lake(tmp_path):
    from egolake.lake import Lake

    return Lake(tmp_path / "lake")


@pytest.fixture(scope="session")
def small_corpus(tmp_path_factory):
    """All four layouts, two actions each, small frames; readable failures on, file-level failures off
    (those have their own tests). Generated once per test session."""
    from tasks.synth import FailureRates, generate_all

    out = tmp_path_factory.mktemp("corpus")
    rates = FailureRates(static_object_narration=0.0, abrupt_camera_motion=0.0, textureless_view=0.0,
                         malformed_annotation=0.0, corrupt_video=0.0)
    generate_all(out, clips=2, seed=11, rates=rates, actions_per_video=2, pinhole_size=(160, 120),
                 fisheye_size=160, trajectory_hz=100.0, nymeria_15fps_fraction=1.0, progress=False)
    return out


def ground_truth(corpus, dataset: str, table: str):
    import pyarrow.parquet as pq

    return pq.read_table(corpus / "ground_truth" / dataset / f"{table}.parquet").to_pandas()


@pytest.fixture(scope="session")
def prefect_api():
    """One temporary Prefect server for the session; subprocesses reach it through PREFECT_API_URL."""
    from prefect.settings import PREFECT_API_URL
    from prefect.testing.utilities import prefect_test_harness

    with prefect_test_harness(server_startup_timeout=120):
        url = PREFECT_API_URL.value()
        previous = os.environ.get("PREFECT_API_URL")
        os.environ["PREFECT_API_URL"] = url
        yield url
        if previous is None:
            os.environ.pop("PREFECT_API_URL", None)
        else:
            os.environ["PREFECT_API_URL"] = previous
