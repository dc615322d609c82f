"""Reproductions of the paper's results: fig5 (planners), fig6 (Spong joint), fig9 (HD arm).

Each module's ``run(out_dir)`` writes ``<fig>.json`` (method -> metrics, plus ``units``)
and ``<fig>.png``, and returns the data.
"""
