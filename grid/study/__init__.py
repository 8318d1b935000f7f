"""Policy studies over many grid runs on the EMA Workbench: the design
(``studies/*.toml``), the outcomes of one run and the study report."""
