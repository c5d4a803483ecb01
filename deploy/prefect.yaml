# egolake deployments: one per flow, all on the process work pool "egolake".
#
# Deploy from the checkout's root (deploy/deploy.sh does exactly this):
#   prefect --no-prompt deploy --all --prefect-file deploy/prefect.yaml
#
# The one place to edit is `definitions` below. Its values are Prefect templates filled from the deploying shell's
# environment at deploy time (deploy/deploy.sh sets defaults for all of them):
#   EGOLAKE_LAKE      the lake (a folder or an fsspec URL such as s3://bucket/lake)
#   EGOLAKE_CORPUS    a folder holding one subfolder per source dataset (ego4d, egoexo4d, hdepic, nymeria);
#                     point single datasets elsewhere by editing `sources` directly
#   EGOLAKE_EXPORT    where `export` writes LeRobot datasets
#   EGOLAKE_CHECKOUT  this repository's checkout on the worker machine (the flows' code and working directory)
#   EGOLAKE_TIMEZONE  the nightly schedule's timezone (IANA name)
# Any parameter can still be overridden per run (UI, `prefect deployment run ... -p key=value`, run_deployment).
name: egolake
prefect-version: 3.9.4

definitions:
  lake: &lake "{{ $EGOLAKE_LAKE }}"
  sources: &sources
    ego4d: "{{ $EGOLAKE_CORPUS }}/ego4d"
    egoexo4d: "{{ $EGOLAKE_CORPUS }}/egoexo4d"
    hdepic: "{{ $EGOLAKE_CORPUS }}/hdepic"
    nymeria: "{{ $EGOLAKE_CORPUS }}/nymeria"
  work_pool: &work_pool
    name: egolake
    work_queue_name: default
    job_variables:
      working_dir: "{{ $EGOLAKE_CHECKOUT }}"
      env:
        EGOLAKE_CHECKOUT: "{{ $EGOLAKE_CHECKOUT }}"
        # flows without an explicit task runner use Prefect's thread pool, unbounded by default: bound it
        PREFECT_TASKS_RUNNER_THREAD_POOL_MAX_WORKERS: "2"
        PREFECT_SERVER_ANALYTICS_ENABLED: "false"
        DO_NOT_TRACK: "1"
        HF_HUB_OFFLINE: "1"

# Code is not built or pushed anywhere: workers run the flows from a checkout of this repository.
build: null
push: null
pull:
  - prefect.deployments.steps.set_working_directory:
      directory: "{{ $EGOLAKE_CHECKOUT }}"

deployments:
  - name: nightly
    entrypoint: flows/ingest.py:ingest
    description: Incremental nightly ingest of every source dataset (only new or changed videos are extracted).
    tags: [egolake, ingest]
    parameters:
      lake: *lake
      sources: *sources
      num_shards: 8
      target_fps: 15.0
    schedules:
      - cron: "0 2 * * *"
        timezone: "{{ $EGOLAKE_TIMEZONE }}"
        active: true
    # one ingest at a time on a lake (concurrent runs are safe but compete for the same videos); a run that would
    # start while one is running waits in the queue
    concurrency_limit:
      limit: 1
      collision_strategy: ENQUEUE
    work_pool: *work_pool

  - name: rerun-failed
    entrypoint: flows/rerun_failed.py:rerun_failed
    description: Re-execute exactly the shards whose latest attempt failed (parameters run / dataset narrow it).
    tags: [egolake, ingest]
    parameters:
      lake: *lake
    concurrency_limit:
      limit: 1
      collision_strategy: ENQUEUE
    work_pool: *work_pool

  - name: curate
    entrypoint: flows/curate.py:curate
    description: Re-curate committed trajectories with other thresholds (delta_bgts, delta_td), no re-extraction.
    tags: [egolake, curate]
    parameters:
      lake: *lake
    concurrency_limit:
      limit: 1
      collision_strategy: ENQUEUE
    work_pool: *work_pool

  - name: export
    entrypoint: flows/export.py:export
    description: Kept gold episodes as LeRobotDataset v3.0 (a no-op when the lake has not changed).
    tags: [egolake, export]
    parameters:
      lake: *lake
      out: "{{ $EGOLAKE_EXPORT }}"
    concurrency_limit:
      limit: 1
      collision_strategy: ENQUEUE
    work_pool: *work_pool
