-- Candidates dropped by the adapters, by reason
SELECT dataset, reason, count(*) AS candidates, any_value(file) AS example_file, any_value(field) AS example_field
FROM rejects GROUP BY dataset, reason ORDER BY dataset, candidates DESC;
