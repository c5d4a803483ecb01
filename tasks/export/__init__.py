"""Export: gold episodes as LeRobotDataset v3.0 (lerobot.py), their frames decoded from the source videos
(frames.py), and trajectory pictures over the start frame (show.py)."""
