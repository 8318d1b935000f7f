"""A whole grid in one process: the `smoke` city's buildings, coordinator and aquifer, no Zenoh.

:class:`grid.launch.inprocess.InProcessGrid` calls the same transitions the
processes of ``grid run smoke`` call, in the same order, and keeps every
message it delivered. Prints the number of messages of each type and the
KPI totals, computed from those messages as the launcher computes them from
the MCAP log. Runs in a few seconds.
"""

import collections

from grid.launch.inprocess import InProcessGrid
from grid.protocol.scenario import load_scenario
from grid.record.kpis import kpi_rows, totals

scenario = load_scenario("smoke")
grid = InProcessGrid(scenario).run()

counts = collections.Counter(msg.TYPE for msg in grid.messages())
print("messages:", ", ".join(f"{n} {kind}" for kind, n in sorted(counts.items())))

for name, value in totals(kpi_rows(grid.trace(), scenario)).items():
    print(f"{name}={value:.6g}")
