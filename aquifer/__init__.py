"""The aquifer: one backend-neutral model description, the embedded
flow + heat-transport solver (default), the FloPy / MODFLOW 6 backend,
thermal metrics and interaction coefficients, and the aquifer process.
Depends on ``grid`` only."""
