-- Why episodes were dropped
SELECT dataset, reject_reason, count(*) AS episodes
FROM episodes WHERE NOT kept
GROUP BY dataset, reject_reason ORDER BY dataset, episodes DESC;
