"""Studies: many runs from one ``study.toml``, executed locally or on Ray, reported from their folders.

``grid`` reads the study file into run configs, ``executors`` run them (process pool or Ray),
``runner`` reuses finished runs and records failures, ``collect`` turns run folders into the
comparison table, ``fleet_for`` bisects fleet size, ``report`` writes report.md and figures.
"""
