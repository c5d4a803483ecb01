-- Episode length histogram (frames, bins of 8), kept and dropped
SELECT (num_frames // 8) * 8 AS frames_from, (num_frames // 8) * 8 + 7 AS frames_to,
       count(*) FILTER (WHERE kept) AS kept, count(*) FILTER (WHERE NOT kept) AS dropped
FROM episodes WHERE num_frames > 0
GROUP BY ALL ORDER BY frames_from;
