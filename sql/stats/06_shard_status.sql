-- Latest attempt of every shard, by stage and status
SELECT stage, dataset, status, count(*) AS units, sum(rows_out) AS rows_out
FROM shards WHERE latest
GROUP BY stage, dataset, status ORDER BY stage, dataset, status;
