"""The hierarchical coordinator: period cycle, coupling constraints
(thermal interaction, net-zero balance), coordination algorithm, well permits
and the coordinator process. Depends on ``grid`` only."""
