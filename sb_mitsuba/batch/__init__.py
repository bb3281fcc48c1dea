"""Batch: many runs from one manifest: parsing and checking it (``manifest``), one job as a
subprocess of the CLI (``jobs``) and scheduling jobs on Ray (``batch``).

Imports ``scene`` and the top level only: a job runs the CLI in a subprocess, so the batch stage
must not import the pipeline's stages (render … outputs).
"""
