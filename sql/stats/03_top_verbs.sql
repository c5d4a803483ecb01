-- Most frequent verbs among kept episodes
SELECT verb, count(*) AS episodes, count(DISTINCT dataset) AS datasets
FROM episodes WHERE kept
GROUP BY verb ORDER BY episodes DESC, verb LIMIT 20;
