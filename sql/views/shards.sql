-- every shard attempt of every stage, from the ledger manifests; latest = the attempt that decides the unit
CREATE OR REPLACE VIEW shards AS
SELECT run_id, flow_run_id, stage, dataset, shard, part, attempt, status, error_type, error_message,
       started_at, finished_at, duration_s, rows_in, rows_out, input_fingerprint, code_version, params_version,
       schema_version, tables, files, manifest,
       attempt = max(attempt) OVER (PARTITION BY stage, dataset, shard, part) AS latest
FROM ledger_records;
