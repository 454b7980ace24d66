"""``lasersurf batch``: many sessions or simulated scans at once on a Dask cluster.

:mod:`~lasersurf.batch.tasks` describes one task (a session to replay, an object x seed to
simulate) and runs it on a worker with the same callables as the single commands;
:mod:`~lasersurf.batch.runner` skips finished tasks, runs the rest on a cluster and collects a row
per task; :mod:`~lasersurf.batch.table` writes ``batch.json`` / ``batch.csv``.
"""
