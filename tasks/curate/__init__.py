"""Curation: the paper's filters (travel distance, BGTS), smoothing, and the 9-dim state/action representation."""
