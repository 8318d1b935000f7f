"""The contract between processes: message schemas and key expressions, the
semantic checks every receiver applies, the local problem a building offers
the coordinator, and the scenario files (``scenarios/*.toml``)."""
