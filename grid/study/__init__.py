"""Policy studies over many grid runs on the EMA Workbench: the design
(``studies/*.toml``), the outcomes of one run, the study report and the
runner that runs the design and writes the report."""
