"""Synthetic egocentric RGB-D corpus in the four source datasets' real layouts, with ground truth (issue 3).

Entry points: `generate(dataset, out_dir, clips, seed, **options)` and `generate_all(out_dir, clips, seed, ...)`.
"""
from tasks.synth.generate import DATASETS, SynthSummary, generate, generate_all
from tasks.synth.plan import FailureRates

__all__ = ["DATASETS", "FailureRates", "SynthSummary", "generate", "generate_all"]
