-- gold: per-dataset normalization statistics of observation.state and action over kept episodes
CREATE OR REPLACE VIEW norm_stats AS SELECT * FROM {{norm_stats}};
