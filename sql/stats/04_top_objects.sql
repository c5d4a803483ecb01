-- Most frequent objects among kept episodes
SELECT object, count(*) AS episodes, count(DISTINCT dataset) AS datasets
FROM episodes WHERE kept
GROUP BY object ORDER BY episodes DESC, object LIMIT 20;
