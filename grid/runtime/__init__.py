"""Running a grid: the Zenoh bus and router, process helpers and logging,
security (certificates, credentials, access policy), MODFLOW 6 discovery and
the launcher that starts one OS process per role."""
