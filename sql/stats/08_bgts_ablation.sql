-- Episodes kept at delta_BGTS = 0.5 / 0.7 / 1.0, travel-distance filter as curated (the paper's Table III counts)
SELECT coalesce(e.dataset, 'all') AS dataset,
       count(*) FILTER (WHERE e.bgts <= 0.5 AND e.travel_distance <= e.delta_td) AS kept_at_0_5,
       count(*) FILTER (WHERE e.bgts <= 0.7 AND e.travel_distance <= e.delta_td) AS kept_at_0_7,
       count(*) FILTER (WHERE e.bgts <= 1.0 AND e.travel_distance <= e.delta_td) AS kept_at_1_0,
       count(*) AS extracted
FROM episodes e
WHERE e.num_frames >= 2
GROUP BY GROUPING SETS ((e.dataset), ())
ORDER BY e.dataset NULLS LAST;
