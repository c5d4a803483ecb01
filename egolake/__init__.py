"""egolake: egocentric video to VLA pretraining data, as a Prefect-orchestrated Parquet/DuckDB lake."""

__version__ = "0.1.0"
