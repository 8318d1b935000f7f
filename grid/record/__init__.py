"""Recording and reading back: the MCAP recorder and reader, replay into
Rerun or onto Zenoh, ``grid inspect`` and the KPI tables."""
