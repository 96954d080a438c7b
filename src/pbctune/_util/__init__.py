"""Layer 1: helpers with no domain knowledge.

Small-matrix linear algebra (`_linalg`), input checks (`_checks`), parsing of
numbers, vectors, gains and ranges (`_parse`), batching (`_batch`), JSON
conversion and safe writes (`_json`), progress reporting (`_progress`).
Nothing here imports from a higher layer.
"""
