"""The ``grid`` command and its built-in sub-commands."""
