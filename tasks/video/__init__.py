"""Video files shared by the stages: decoding clip windows (ingest, export, show) and writing MP4 (show, rollouts)."""
