-- one row per flow run, with its outcome
CREATE OR REPLACE VIEW runs AS
SELECT r.*, (SELECT count(*) FROM ledger_records l WHERE l.run_id = r.run_id) AS attempts
FROM run_records r;
