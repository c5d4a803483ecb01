"""The lake on s3:// through s3fs, against a local S3-compatible server (moto's standalone server on loopback)."""
import socket

import pytest

import sample_rows

from egolake import catalog
from egolake.lake import Lake

CREDENTIALS = {"key": "testing", "secret": "testing"}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def s3_endpoint():
    from moto.server import ThreadedMotoServer

    port = _free_port()
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=port)
    server.start()
    endpoint = f"http://127.0.0.1:{port}"
    import boto3

    boto3.client("s3", endpoint_url=endpoint, aws_access_key_id="testing", aws_secret_access_key="testing",
                 region_name="us-east-1").create_bucket(Bucket="egolake-test")
    yield endpoint
    server.stop()


def test_s3_round_trip(s3_endpoint, monkeypatch, tmp_path):
    monkeypatch.setenv("EGOLAKE_CACHE", str(tmp_path / "cache"))
    options = {**CREDENTIALS, "endpoint_url": s3_endpoint, "skip_instance_cache": True}
    lake = Lake("s3://egolake-test/lakes/one", storage_options=options)
    assert lake.url == "s3://egolake-test/lakes/one"
    first = sample_rows.episodes(25, dataset="nymeria", seed=1)
    for attempt_seed in (1, 1):  # the same shard twice: the second supersedes the first
        with lake.attempt(stage="curate", dataset="nymeria", shard=4, run_id=f"r{attempt_seed}") as att:
            att.write("episodes", sample_rows.episodes(25, dataset="nymeria", seed=attempt_seed))
    assert att.files[0]["path"].startswith("gold/episodes/dataset=nymeria/shard=4/")

    # a fresh client (no shared caches) sees exactly the committed rows
    reader = Lake("s3://egolake-test/lakes/one", storage_options=options)
    table = reader.read_table("episodes")
    assert table.num_rows == 25
    assert table.column("bgts").to_pylist() == first.column("bgts").to_pylist()
    assert sorted(m["attempt"] for m in reader.manifests()) == [1, 2]

    with catalog.connect(reader) as con:
        assert con.execute("SELECT count(*), count(DISTINCT episode_id) FROM episodes").fetchone() == (25, 25)
        assert con.execute("SELECT count(*) FROM shards WHERE status = 'succeeded'").fetchone()[0] == 2
    assert reader.fs.exists("egolake-test/lakes/one/catalog.duckdb")
    assert reader.gc(orphan_grace_s=0) == {"superseded": 1, "orphaned": 0}
    assert reader.read_table("episodes").num_rows == 25


def test_read_only_open_of_a_mistyped_bucket_creates_nothing(s3_endpoint):
    import boto3

    from egolake.errors import LakeError

    options = {**CREDENTIALS, "endpoint_url": s3_endpoint, "skip_instance_cache": True}
    with pytest.raises(LakeError, match="no lake at s3://egolake-tset/lake"):
        Lake("s3://egolake-tset/lake", storage_options=options, create=False)
    client = boto3.client("s3", endpoint_url=s3_endpoint, aws_access_key_id="testing",
                          aws_secret_access_key="testing", region_name="us-east-1")
    assert [b["Name"] for b in client.list_buckets()["Buckets"]] == ["egolake-test"]


def test_s3_leases_and_attempt_numbers_use_conditional_puts(s3_endpoint, monkeypatch, tmp_path):
    """Two clients of one bucket: If-None-Match makes creation exclusive, so one lease holder at a time and no
    attempt number taken twice."""
    import threading

    options = {**CREDENTIALS, "endpoint_url": s3_endpoint, "skip_instance_cache": True}
    url = "s3://egolake-test/lakes/leases"
    first, second = Lake(url, storage_options=options), Lake(url, storage_options=options)
    assert first._create_exclusive("_ledger/probe", b"one") is True
    assert second._create_exclusive("_ledger/probe", b"two") is False
    assert second.fs.cat_file("egolake-test/lakes/leases/_ledger/probe") == b"one"

    lease = first.lease("extract", "ego4d", 0, "p1", run_id="first")
    got = []
    waiter = threading.Thread(target=lambda: got.append(second.lease("extract", "ego4d", 0, "p1", poll_s=0.05)))
    waiter.start()
    waiter.join(timeout=1.5)
    assert waiter.is_alive() and not got, "the second client waits while the first holds the unit"
    lease.release()
    waiter.join(timeout=30)
    (taken,) = got
    assert taken.record["run_id"] is None and taken.generation == 1
    taken.release()
    assert second._lease_generations("extract~ego4d~0~p1") == [], "released"

    def write(lake, name):
        for i in range(3):
            with lake.attempt(stage="curate", dataset="ego4d", shard=1, part=f"{name}{i}", run_id=name) as att:
                att.write("episodes", sample_rows.episodes(2, dataset="ego4d", seed=i, start=10 * i))

    writers = [threading.Thread(target=write, args=(lake, name)) for lake, name in ((first, "a"), (second, "b"))]
    for w in writers:
        w.start()
    for w in writers:
        w.join(timeout=120)
    assert sorted(m["attempt"] for m in first.manifests("curate")) == [1, 2, 3, 4, 5, 6]


def test_s3_object_overwritten_after_commit_is_found_by_its_etag(s3_endpoint, monkeypatch, tmp_path):
    import boto3

    from egolake.errors import LakeError

    monkeypatch.setenv("EGOLAKE_CACHE", str(tmp_path / "cache"))
    options = {**CREDENTIALS, "endpoint_url": s3_endpoint, "skip_instance_cache": True}
    lake = Lake("s3://egolake-test/lakes/etag", storage_options=options)
    with lake.attempt(stage="curate", dataset="nymeria", shard=0, run_id="r1") as att:
        rel = att.write("episodes", sample_rows.episodes(5, dataset="nymeria", seed=1))
    (entry,) = att.files
    key = f"lakes/etag/{rel}"
    client = boto3.client("s3", endpoint_url=s3_endpoint, aws_access_key_id="testing",
                          aws_secret_access_key="testing", region_name="us-east-1")
    assert entry["etag"] == client.head_object(Bucket="egolake-test", Key=key)["ETag"].strip('"')
    body = bytearray(client.get_object(Bucket="egolake-test", Key=key)["Body"].read())
    body[len(body) // 2] ^= 0xFF  # same size, other bytes: a new ETag
    client.put_object(Bucket="egolake-test", Key=key, Body=bytes(body))
    with pytest.raises(LakeError, match=f"committed file s3://egolake-test/{key} has ETag [0-9a-f]+, its commit "
                                        f"wrote {entry['etag']}"):
        catalog.refresh(Lake("s3://egolake-test/lakes/etag", storage_options=options))
