"""The platform core: scenario configuration, message schemas, the Zenoh bus,
the launcher, the recorder, replay, Rerun views and the ``grid`` command.

``grid`` is what every other package depends on; it never imports
``agents``, ``coordinator`` or ``aquifer`` (the dependency rule, README).
"""

__version__ = "0.1.0"
