-- silver: extracted 6DoF object trajectories (status 'ok' or 'failed' with its error)
CREATE OR REPLACE VIEW trajectories AS SELECT * FROM {{trajectories}};
