"""The command lines of a run's processes, as pure functions of the run's settings.

:class:`ChildArgs` holds what every process of one run is told (the router's
endpoint, the run id, the launcher's pid, the log level, the Zenoh
configuration of each role); the functions below add what one kind needs.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path


def role_of(name: str) -> str:
    """A process's security role: an agent's is its building id; a restarted service
    (``recorder.1``, ``aquifer.2``) keeps its service's."""
    return name.removeprefix("agent-").split(".", 1)[0]


@dataclass
class ChildArgs:
    """The options every process of a run shares (``grid.runtime.proc.add_common_args``)."""

    endpoint: str
    run_id: str
    proc_dir: Path
    parent_pid: int
    log_level: str
    #: role -> its Zenoh configuration file (security on; empty without)
    zenoh_configs: dict[str, Path] = field(default_factory=dict)

    def zenoh_arg(self, name: str) -> list[str]:
        """``--zenoh-config FILE`` of the process's role (none without security)."""
        role = role_of(name)
        return ["--zenoh-config", str(self.zenoh_configs[role])] if role in self.zenoh_configs else []

    def common(self, name: str) -> list[str]:
        """``--connect``, ``--run-id``, ``--stats-file``, ``--parent-pid``, ``--log-level`` (and the Zenoh config)."""
        return [
            "--connect",
            self.endpoint,
            "--run-id",
            self.run_id,
            "--stats-file",
            str(self.proc_dir / f"{name}.json"),
            "--parent-pid",
            str(self.parent_pid),
            "--log-level",
            self.log_level,
            *self.zenoh_arg(name),
        ]

    def router(self, name: str, listen: str, ready_file: Path) -> list[str]:
        """The router listening on ``listen``, reporting what it bound into ``ready_file``."""
        return [
            "--listen",
            listen,
            "--ready-file",
            str(ready_file),
            "--parent-pid",
            str(self.parent_pid),
            "--log-level",
            self.log_level,
            *self.zenoh_arg("router"),
        ]

    def coordinator(self, scenario: str, waits: Sequence[str], algorithm: str) -> list[str]:
        """The coordinator, whose first clock waits for the tokens of ``waits``."""
        return [
            *self.common("coordinator"),
            "--scenario",
            scenario,
            *[a for w in waits for a in ("--wait-for", w)],
            "--algorithm",
            algorithm,
        ]

    def aquifer(self, name: str, scenario: str, checkpoint: Path) -> list[str]:
        """The aquifer, checkpointing into ``checkpoint`` (a restarted one resumes from it)."""
        return [*self.common(name), "--scenario", scenario, "--checkpoint", str(checkpoint)]

    def agent(self, building_id: str, scenario: str) -> list[str]:
        """One building's agent process."""
        return [*self.common(f"agent-{building_id}"), "--id", building_id, "--scenario", scenario]

    def agent_host(self, name: str, group: Sequence[str], scenario: str) -> list[str]:
        """An agent host: one import, one forked process per building of ``group`` (agents/host.py)."""
        args = [*self.common(name), "--ids", ",".join(group), "--name", name, "--scenario", scenario]
        args += ["--agent-stats-file", str(self.proc_dir / "agent-{id}.json"), "--agent-log-dir", str(self.proc_dir)]
        if group[0] in self.zenoh_configs:  # security: each building its own role's configuration
            args += ["--zenoh-config", str(self.zenoh_configs[group[0]].parent / "{id}.json5")]
        return args

    def recorder(self, name: str, mcap: Path) -> list[str]:
        """The recorder writing ``mcap`` (a restarted one: the next segment)."""
        return [*self.common(name), "--out", str(mcap)]


def scenario_arg(scenario: str) -> str:
    """The scenario as the children are given it: a file path made absolute, a name as it is."""
    if scenario.endswith(".toml") or "/" in scenario:
        return str(Path(scenario).resolve())
    return scenario
