"""Parquet shards: the schema (derived from ``record.FIELDS``), the atomic deterministic writer,
completion markers, the index, ``validate``, and ``pages`` (the reader's decode of the array
columns straight from their pages). Imports without torch (the reader is ``datagen.reader``)."""

from .schema import (FLOAT16_FIELDS, SCHEMA_VERSION, SchemaMeta, arrow_schema, record_to_row, records_to_table,
                     pairs_table, row_group_pairs, row_to_arrays, schema_metadata, table_pairs,
                     table_to_arrays)
from .writer import (ROW_GROUP_PAIRS, ShardInfo, marker_valid, read_index, read_marker, shard_name,
                     temp_files, write_failures, write_index, write_marker, write_shard)

__all__ = [
    "FLOAT16_FIELDS", "SCHEMA_VERSION", "SchemaMeta", "arrow_schema", "record_to_row", "records_to_table",
    "pairs_table", "row_group_pairs", "row_to_arrays", "schema_metadata", "table_pairs", "table_to_arrays", "ROW_GROUP_PAIRS", "ShardInfo", "marker_valid",
    "read_index", "read_marker", "shard_name", "temp_files", "write_failures", "write_index", "write_marker",
    "write_shard",
]
