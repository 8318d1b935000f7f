"""The machinery of a running grid: the Zenoh bus and router, process helpers
and logging, agent hosts, security (certificates, credentials, access policy)
and MODFLOW 6 discovery. The launcher that starts one OS process per role
builds on these and on :mod:`grid.record`, a layer up: :mod:`grid.launch`."""
