"""The folder contracts as code: one module per folder's files, their typed records, one
load/dump.

Below the stages: a module here imports only the common modules (contracts, errors, atomic),
never a stage package, so every stage reads and writes a file through the same record.
"""
