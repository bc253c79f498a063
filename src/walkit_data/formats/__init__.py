"""The folder contracts as code: one module per file kind, its typed records and their one
load/dump."""
