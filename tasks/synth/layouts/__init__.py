"""Writers of the four source datasets' real on-disk layouts (reference/dataset-layouts.md)."""
