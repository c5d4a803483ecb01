-- Distinct verbs and objects among kept episodes (the paper's Table I)
SELECT dataset, count(*) AS kept_episodes, count(DISTINCT verb) AS verbs, count(DISTINCT object) AS objects
FROM episodes WHERE kept
GROUP BY dataset ORDER BY dataset;
