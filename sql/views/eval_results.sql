-- gold: one row per simulated evaluation rollout
CREATE OR REPLACE VIEW eval_results AS SELECT * FROM {{eval_results}};
