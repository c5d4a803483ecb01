"""Ingestion over the lake: incremental planning of commit units, and the per-unit extraction stage."""
