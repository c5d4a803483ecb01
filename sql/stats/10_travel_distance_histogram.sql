-- Travel distance histogram (metres, bins of 0.1 m), kept and dropped
SELECT round(floor(travel_distance * 10) / 10, 1) AS metres_from,
       count(*) FILTER (WHERE kept) AS kept, count(*) FILTER (WHERE NOT kept) AS dropped
FROM episodes WHERE travel_distance IS NOT NULL
GROUP BY ALL ORDER BY metres_from;
