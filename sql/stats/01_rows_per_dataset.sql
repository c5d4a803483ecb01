-- Rows per dataset in each zone
SELECT d.dataset,
       (SELECT count(*) FROM clips c WHERE c.dataset = d.dataset) AS clips,
       (SELECT count(*) FROM trajectories t WHERE t.dataset = d.dataset AND t.status = 'ok') AS trajectories_ok,
       (SELECT count(*) FROM trajectories t WHERE t.dataset = d.dataset AND t.status = 'failed') AS trajectories_failed,
       (SELECT count(*) FROM episodes e WHERE e.dataset = d.dataset) AS episodes,
       (SELECT count(*) FROM episodes e WHERE e.dataset = d.dataset AND e.kept) AS episodes_kept
FROM (SELECT dataset FROM clips UNION SELECT dataset FROM trajectories UNION SELECT dataset FROM episodes) d
ORDER BY d.dataset;
