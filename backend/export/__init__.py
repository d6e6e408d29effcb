"""Exports for analysts: a session or a whole study as one ZIP archive, streamed.

The archive's layout is modelled on BIDS (``backend.export.layout``); each recorded stream
becomes CSV and Parquet with a JSON sidecar, the study database's tables become TSV files
with JSON sidecars. ``backend.export.archive`` writes the archive in chunks, so a long
session never has to fit in memory.
"""
