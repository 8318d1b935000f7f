"""Running a whole grid: the launcher behind ``grid run``.

It starts one OS process per role over :mod:`grid.runtime` (router, bus,
process helpers), and afterwards reads the run's log back with
:mod:`grid.record` (the MCAP reader, the KPI tables) into ``summary.json``,
``kpis.csv`` and the plots, so it sits above both (the layers:
docs/architecture.md).
"""
