"""EgoScaler extraction stages 2-4 as plain functions over arrays. Usage for one clip:

    backends = build_backends(ExtractConfig(segmenter="motion"))   # once per worker
    try:
        row = extract(clip_input, backends).row()
    except ExtractionError as error:
        row = failed_row(clip_input, error, backends)
"""
from tasks.errors import ExtractionError
from tasks.extract.backends import Backends, ExtractConfig, PipelineParams, build_backends
from tasks.extract.clip import ClipInput
from tasks.extract.pipeline import EXTRACTOR_VERSION, Extraction, extract, failed_row

__all__ = ["Backends", "ClipInput", "EXTRACTOR_VERSION", "ExtractConfig", "Extraction", "ExtractionError",
           "PipelineParams", "build_backends", "extract", "failed_row"]
