"""Formats, DuckDB/Parquet persistence, ingest, queries, reports and the CLI."""
