"""Arrow schemas of every lake table (the lake contract of DESIGN.md), versioned and validated on write."""
from schemas.tables import SCHEMA_VERSION, TABLE_ZONE, TABLES, empty_table, from_rows, validate

__all__ = ["SCHEMA_VERSION", "TABLE_ZONE", "TABLES", "empty_table", "from_rows", "validate"]
