"""The message bus: a small interface over Eclipse Zenoh, and an in-process twin.

Every process talks through a :class:`Bus`:

* :meth:`Bus.publish` sends one validated message (:mod:`grid.protocol.messages`) and
  counts it per key expression (the sender's ``published`` figure of the run
  summary);
* :meth:`Bus.subscribe` delivers ``(key, payload)`` to a callback — callbacks
  run on the transport's threads, so they should only enqueue;
* liveliness tokens and a liveliness subscriber (agent set tracking);
* a queryable and :meth:`Bus.query` (interaction coefficients).

:class:`ZenohBus` is the real transport. Its sessions always use explicit
endpoints (``connect`` / ``listen``) and never multicast scouting (unreliable
in containers, and noisy on shared networks). :class:`InProcessHub` /
:class:`InProcessBus` deliver the same calls inside one Python process, so
the coordination logic can be unit-tested without sockets (like httpx's
``MockTransport``).

Security options (TLS, user/password, access control) are plain Zenoh
configuration: pass a JSON5 file as ``config_file``; the endpoints and the
scouting switch given here are applied on top of it.

Gaps in a subscriber's life (a recorder restarted by the launcher) are
bridged by Zenoh's publisher cache: without a ``config_file`` every publisher
is a Zenoh *advanced publisher* that keeps its last
:func:`publisher_cache_samples` samples per key, and a subscriber declared
with ``history=True`` (the recorder) is an advanced subscriber that, when it
starts and whenever a publisher appears, fetches what the publishers still
hold. Timestamping is switched on for that (the cache needs it). With
security on, the access-control policy (:func:`grid.runtime.security.acl_policy`)
grants each role the cache's ``<key>/@adv/**`` key space of its own keys only.

A client session that loses its router keeps retrying the listed
``connect`` endpoints (``connect/exit_on_failure`` off; retry after 200 ms,
doubling up to 1 s), and once the router is back on the same endpoint it
redeclares its subscribers, queryables and liveliness tokens by itself
(measured with eclipse-zenoh 1.10: messages flow again within a retry
period). :meth:`ZenohBus.connected` says whether a router is reachable now
and :attr:`ZenohBus.link_losses` counts the losses of the router link, so a
process can tell "the router is gone" from "the coordinator is gone".
"""

from __future__ import annotations

import collections
import fnmatch
import json
import logging
import os
import re
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

from grid.errors import BusError

if TYPE_CHECKING:  # the router process does not need numpy / pydantic
    from typing import Self

    import zenoh

    from grid.protocol.messages import Message

log = logging.getLogger(__name__)

#: callback(key, payload)
SampleCallback = Callable[[str, bytes], None]
#: on_oversize(key, size_bytes): a sample larger than the bus's limit was dropped before parsing
OversizeCallback = Callable[[str, int], None]
#: callback(key, alive)
LivelinessCallback = Callable[[str, bool], None]
#: handler(key, payload) -> list of (reply_key, payload)
QueryHandler = Callable[[str, bytes], list[tuple[str, bytes]]]

DEFAULT_PORT = 7447


def publisher_cache_samples() -> int:
    """Samples each publisher keeps per key for late or restarted subscribers: ``$GRID_PUBLISHER_CACHE`` or 128.

    0 switches the cache off (plain publishers).
    """
    try:
        return max(0, int(os.environ.get("GRID_PUBLISHER_CACHE", 128)))
    except ValueError:
        return 128


def max_payload_bytes() -> int:
    """The largest payload a process accepts [bytes]: ``$GRID_MAX_PAYLOAD_BYTES`` or 32 MiB.

    Larger samples are dropped before they are parsed (a receiver never holds
    the JSON of a huge forged message), counted per key and logged. The largest
    honest messages are interaction replies of big cities (wells² coefficients).
    """
    try:
        return max(1024, int(os.environ.get("GRID_MAX_PAYLOAD_BYTES", 32 * 2**20)))
    except ValueError:
        return 32 * 2**20


@dataclass(frozen=True)
class BusConfig:
    """How to open a session.

    ``mode`` is ``client`` for every platform process (they reach each other
    through a router), ``router`` for :mod:`grid.runtime.router`, ``peer`` only for
    special set-ups. Endpoints look like ``tcp/127.0.0.1:7447``.
    """

    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    mode: str = "client"
    config_file: str | None = None
    lease_ms: int | None = None
    #: Zenoh's shared-memory transport. Off by default: the platform's messages
    #: are small, it only helps on one host, and its pools count in every
    #: process's resident memory.
    shared_memory: bool = False

    @property
    def uses_cache(self) -> bool:
        """Advanced publishers / subscribers (publisher cache), see the module doc."""
        return self.mode != "router" and publisher_cache_samples() > 0

    def __post_init__(self) -> None:
        if self.mode not in ("client", "peer", "router"):
            raise BusError(f"mode = {self.mode!r}: one of client, peer, router")
        for ep in (*self.connect, *self.listen):
            if not re.match(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/.+", ep):
                raise BusError(f"endpoint = {ep!r}: expected e.g. tcp/127.0.0.1:7447")
        if self.mode == "client" and not self.connect:
            raise BusError("a client session needs at least one --connect endpoint (no scouting)")

    @classmethod
    def client(cls, *connect: str, config_file: str | None = None) -> BusConfig:
        return cls(connect=tuple(connect), mode="client", config_file=config_file)


def zenoh_config(cfg: BusConfig) -> zenoh.Config:
    """Build a :class:`zenoh.Config` from a :class:`BusConfig`."""
    import zenoh

    try:
        conf = zenoh.Config.from_file(cfg.config_file) if cfg.config_file else zenoh.Config()
    except zenoh.ZError as exc:  # a missing or malformed file
        raise BusError(f"cannot read Zenoh config {cfg.config_file!r}: {exc}") from None
    conf.insert_json5("mode", json.dumps(cfg.mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    conf.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    conf.insert_json5("transport/shared_memory/enabled", "true" if cfg.shared_memory else "false")
    if cfg.lease_ms is not None:
        conf.insert_json5("transport/link/tx/lease", str(int(cfg.lease_ms)))
    if cfg.uses_cache:
        conf.insert_json5("timestamping/enabled", "true")
    if cfg.mode != "client" and not cfg.connect:
        # a router or peer session spends `scouting/delay` (500 ms by default) inside open()
        # looking for other nodes before anything else; with scouting off and no endpoint to
        # connect there is nobody to find (the run's router: open() 0.50 s -> 0.001 s)
        conf.insert_json5("scouting/delay", "0")
    if cfg.mode == "client":
        # keep retrying the router for a while instead of failing at once, and reconnect
        # (same endpoint) whenever the link to it is lost
        conf.insert_json5("connect/timeout_ms", "10000")
        conf.insert_json5("connect/exit_on_failure", "false")
        conf.insert_json5(
            "connect/retry", json.dumps({"period_init_ms": 200, "period_max_ms": 1000, "period_increase_factor": 2})
        )
    return conf


class Bus(Protocol):
    """What a process needs from the transport."""

    name: str
    published: collections.Counter[str]
    #: samples larger than this are dropped before parsing [bytes]
    max_payload: int

    def publish(self, key: str, msg: Message) -> None: ...
    def publish_raw(self, key: str, payload: bytes) -> None: ...
    def subscribe(
        self,
        key_expr: str,
        callback: SampleCallback,
        on_oversize: OversizeCallback | None = None,
        history: bool = False,
    ) -> None: ...
    def declare_token(self, key: str) -> None: ...
    def undeclare_token(self, key: str) -> None: ...
    def subscribe_liveliness(self, key_expr: str, callback: LivelinessCallback, history: bool = True) -> None: ...
    def alive(self, key_expr: str, timeout_s: float = 1.0) -> list[str]: ...
    def declare_queryable(self, key: str, handler: QueryHandler) -> None: ...
    def query(self, selector: str, payload: bytes = b"", timeout_s: float = 5.0) -> list[tuple[str, bytes]]: ...
    def close(self) -> None: ...


class _BusBase:
    def __init__(self, name: str) -> None:
        self.name = name
        self.published: collections.Counter[str] = collections.Counter()
        #: samples dropped before parsing because they were larger than ``max_payload`` (key -> count)
        self.dropped_oversize: collections.Counter[str] = collections.Counter()
        self.max_payload = max_payload_bytes()
        self._lock = threading.Lock()

    def _oversize(self, key: str, size: int, on_oversize: OversizeCallback | None) -> None:
        with self._lock:
            self.dropped_oversize[key] += 1
        log.warning(
            "%s: dropped a %d-byte sample on %s before parsing (limit %d bytes)", self.name, size, key, self.max_payload
        )
        if on_oversize is not None:
            on_oversize(key, size)

    def _count(self, key: str) -> None:
        with self._lock:
            self.published[key] += 1

    def publish(self, key: str, msg: Message) -> None:
        """Send one message on ``key`` and count it."""
        self._put(key, msg.to_bytes())
        self._count(key)

    def publish_raw(self, key: str, payload: bytes) -> None:
        """Send bytes that are not (necessarily) a valid message — tests, replay."""
        self._put(key, payload)
        self._count(key)

    def _put(self, key: str, payload: bytes) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError


def _call_unannotated(method: Callable[[], object]) -> None:
    """Call a Zenoh method its type stubs leave unannotated (``Query.drop``, ``Session.close``)."""
    method()


class _Declared(Protocol):
    """A Zenoh entity that is undeclared on close (publisher, subscriber, queryable, token)."""

    def undeclare(self) -> None: ...


class ZenohBus(_BusBase):
    """A Zenoh session with the platform's conventions (see module doc)."""

    def __init__(self, cfg: BusConfig, name: str = "process") -> None:
        super().__init__(name)
        import zenoh

        self._zenoh = zenoh
        self.cfg = cfg
        try:
            self.session = zenoh.open(zenoh_config(cfg))
        except zenoh.ZError as exc:
            raise BusError(
                f"cannot open Zenoh session ({cfg.mode}, connect={list(cfg.connect)}, listen={list(cfg.listen)}): {exc}"
            ) from None
        self._publishers: dict[str, Any] = {}
        self._entities: list[_Declared] = []
        self._tokens: dict[str, _Declared] = {}
        self._closed = False
        #: losses of a router link (transport closed) since the session opened
        self.link_losses = 0
        self._listener: Any = None
        if cfg.mode == "client":
            delete = zenoh.SampleKind.DELETE

            def _on_transport(ev: Any) -> None:
                if ev.kind == delete:
                    self.link_losses += 1
                    log.warning("%s: the link to the router is lost; reconnecting", self.name)

            try:
                self._listener = self.session.info.declare_transport_events_listener(_on_transport)
            except (AttributeError, zenoh.ZError):  # an older zenoh without transport events: connected() still works
                log.debug("%s: no transport events listener", name, exc_info=True)
        log.debug("%s: session %s open (%s)", name, self.session.zid(), cfg.mode)

    def connected(self) -> bool:
        """Is a router reachable now? (always True for a router session)"""
        if self.cfg.mode == "router" or self._closed:
            return not self._closed
        try:
            return bool(self.session.info.routers_zid())
        except Exception:  # a predicate asked from any thread, also while the session closes: never raises
            return False

    # -- pub/sub
    def _put(self, key: str, payload: bytes) -> None:
        if self._closed:
            raise BusError(f"{self.name}: publish on a closed session ({key})")
        pub = self._publishers.get(key)
        if pub is None:
            # BLOCK: never drop under load (recorded must equal published).
            # Not express: with eclipse-zenoh 1.10 express publishers lost most of a
            # burst in a test here (74 of 3000 samples arrived), batched ones none.
            block = self._zenoh.CongestionControl.BLOCK
            if self.cfg.uses_cache:
                import zenoh.ext as zext

                pub = zext.declare_advanced_publisher(
                    self.session,
                    key,
                    congestion_control=block,
                    cache=zext.CacheConfig(publisher_cache_samples()),
                    publisher_detection=True,
                )
            else:
                pub = self.session.declare_publisher(key, congestion_control=block)
            self._publishers[key] = pub
        pub.put(payload)

    def subscribe(
        self,
        key_expr: str,
        callback: SampleCallback,
        on_oversize: OversizeCallback | None = None,
        history: bool = False,
    ) -> None:
        """Deliver every sample on ``key_expr``; with ``history`` (and the cache on) also what the
        publishers still hold when this subscriber starts or a publisher appears."""

        def _on_sample(sample: zenoh.Sample) -> None:
            try:
                size = len(sample.payload)
                if size > self.max_payload:  # before parsing, before even copying it
                    self._oversize(str(sample.key_expr), size, on_oversize)
                    return
                callback(str(sample.key_expr), sample.payload.to_bytes())
            except Exception:  # a callback must never kill the transport thread
                log.exception("%s: subscriber callback failed on %s", self.name, sample.key_expr)

        if history and self.cfg.uses_cache:
            import zenoh.ext as zext

            self._entities.append(
                zext.declare_advanced_subscriber(
                    self.session,
                    key_expr,
                    _on_sample,
                    history=zext.HistoryConfig(detect_late_publishers=True),
                    subscriber_detection=True,
                )
            )
            return
        self._entities.append(self.session.declare_subscriber(key_expr, _on_sample))

    # -- liveliness
    def declare_token(self, key: str) -> None:
        self._tokens[key] = self.session.liveliness().declare_token(key)

    def undeclare_token(self, key: str) -> None:
        tok = self._tokens.pop(key, None)
        if tok is not None:
            tok.undeclare()

    def subscribe_liveliness(self, key_expr: str, callback: LivelinessCallback, history: bool = True) -> None:
        put = self._zenoh.SampleKind.PUT

        def _on_sample(sample: zenoh.Sample) -> None:
            try:
                callback(str(sample.key_expr), sample.kind == put)
            except Exception:  # a callback must never kill the transport thread
                log.exception("%s: liveliness callback failed on %s", self.name, sample.key_expr)

        self._entities.append(self.session.liveliness().declare_subscriber(key_expr, _on_sample, history=history))

    def alive(self, key_expr: str, timeout_s: float = 1.0) -> list[str]:
        keys = []
        for reply in self.session.liveliness().get(key_expr, timeout=timeout_s):
            if reply.ok is not None:
                keys.append(str(reply.ok.key_expr))
        return sorted(set(keys))

    # -- queries
    def declare_queryable(self, key: str, handler: QueryHandler) -> None:
        def _on_query(query: zenoh.Query) -> None:
            try:
                payload = query.payload.to_bytes() if query.payload is not None else b""
                for reply_key, data in handler(str(query.selector.key_expr), payload):
                    query.reply(reply_key, data)
            except Exception as exc:  # a handler must never kill the transport thread: the querier gets the error
                log.exception("%s: queryable %s failed", self.name, key)
                try:
                    query.reply_err(str(exc).encode())
                except Exception:  # the querier may be gone; still in the transport thread
                    pass
            finally:
                _call_unannotated(query.drop)

        self._entities.append(self.session.declare_queryable(key, _on_query))

    def query(self, selector: str, payload: bytes = b"", timeout_s: float = 5.0) -> list[tuple[str, bytes]]:
        # Replies come on each replier's own key; no consolidation so that several
        # repliers on one wildcard are all kept (Zenoh merges replies given on one wildcard key).
        out = []
        kwargs: dict[str, Any] = dict(timeout=timeout_s, consolidation=self._zenoh.ConsolidationMode.NONE)
        if payload:
            kwargs["payload"] = payload
        for reply in self.session.get(selector, **kwargs):
            if reply.ok is not None:
                size = len(reply.ok.payload)
                if size > self.max_payload:
                    self._oversize(str(reply.ok.key_expr), size, None)
                    continue
                out.append((str(reply.ok.key_expr), reply.ok.payload.to_bytes()))
            else:
                log.warning("%s: query %s: error reply %s", self.name, selector, reply.err.payload.to_bytes()[:200])
        return out

    def flush(self, timeout_s: float = 5.0) -> None:
        """Return once the router has everything published so far.

        Closing a session right after a burst can drop what is still queued
        (seen under CPU load). A query travels the same link behind the data
        and its final reply comes back after the router read them; no
        queryable answers on the flush key, so waiting for it is a flush.
        """
        if self.cfg.mode == "router":
            return
        try:
            for _ in self.session.get(f"ates/_flush/{self.session.zid()}", timeout=timeout_s):
                pass
        except Exception:  # best effort before close(), which must go on whatever happens
            log.debug("%s: flush query failed", self.name, exc_info=True)

    def close(self) -> None:
        if self._closed:
            return
        if sum(self.published.values()):
            self.flush()
        self._closed = True
        for tok in list(self._tokens.values()):
            try:
                tok.undeclare()
            except Exception:  # closing goes on whatever one entity raises (the session may be half gone)
                pass
        self._tokens.clear()
        if self._listener is not None:
            self._entities.append(self._listener)
            self._listener = None
        for ent in self._entities + list(self._publishers.values()):
            try:
                ent.undeclare()
            except Exception:  # closing goes on whatever one entity raises (the session may be half gone)
                pass
        self._entities.clear()
        self._publishers.clear()
        try:
            _call_unannotated(self.session.close)
        except Exception:  # the last step of close(): reported, never raised
            log.debug("%s: session close raised", self.name, exc_info=True)


# --------------------------------------------------------------------------- in-process


def key_matches(key_expr: str, key: str) -> bool:
    """Zenoh key-expression matching for ``*`` (one chunk) and ``**`` (any chunks)."""
    pat = key_expr.split("/")
    parts = key.split("/")

    def match(i: int, j: int) -> bool:
        if i == len(pat):
            return j == len(parts)
        if pat[i] == "**":
            return any(match(i + 1, jj) for jj in range(j, len(parts) + 1))
        if j == len(parts):
            return False
        chunk = pat[i]
        ok = chunk == parts[j] or chunk == "*" or ("*" in chunk and fnmatch.fnmatchcase(parts[j], chunk))
        return ok and match(i + 1, j + 1)

    return match(0, 0)


@dataclass
class InProcessHub:
    """A bus inside one process: delivers every publish synchronously."""

    subscribers: list[tuple[str, SampleCallback, InProcessBus]] = field(default_factory=list)
    live_subscribers: list[tuple[str, LivelinessCallback]] = field(default_factory=list)
    tokens: dict[str, int] = field(default_factory=dict)
    queryables: list[tuple[str, QueryHandler]] = field(default_factory=list)
    lock: threading.RLock = field(default_factory=threading.RLock)
    #: every (key, payload) ever published, in order — for test assertions
    trace: list[tuple[str, bytes]] = field(default_factory=list)

    def session(self, name: str) -> InProcessBus:
        return InProcessBus(self, name)


class InProcessBus(_BusBase):
    """The :class:`Bus` interface over an :class:`InProcessHub`."""

    def __init__(self, hub: InProcessHub, name: str) -> None:
        super().__init__(name)
        self.hub = hub
        self._my_tokens: list[str] = []
        self._closed = False
        self.link_losses = 0

    def connected(self) -> bool:
        return not self._closed

    def _put(self, key: str, payload: bytes) -> None:
        if self._closed:
            raise BusError(f"{self.name}: publish on a closed session ({key})")
        with self.hub.lock:
            self.hub.trace.append((key, payload))
            targets = [(cb, bus) for kx, cb, bus in self.hub.subscribers if not bus._closed and key_matches(kx, key)]
        for cb, _bus in targets:
            cb(key, payload)

    def subscribe(
        self,
        key_expr: str,
        callback: SampleCallback,
        on_oversize: OversizeCallback | None = None,
        history: bool = False,
    ) -> None:
        def _limited(key: str, payload: bytes) -> None:
            if len(payload) > self.max_payload:
                self._oversize(key, len(payload), on_oversize)
                return
            callback(key, payload)

        with self.hub.lock:
            self.hub.subscribers.append((key_expr, _limited, self))

    def _live_event(self, key: str, alive: bool) -> None:
        with self.hub.lock:
            targets = [cb for kx, cb in self.hub.live_subscribers if key_matches(kx, key)]
        for cb in targets:
            cb(key, alive)

    def declare_token(self, key: str) -> None:
        with self.hub.lock:
            self.hub.tokens[key] = self.hub.tokens.get(key, 0) + 1
            self._my_tokens.append(key)
        self._live_event(key, True)

    def undeclare_token(self, key: str) -> None:
        with self.hub.lock:
            if key not in self._my_tokens:
                return
            self._my_tokens.remove(key)
            self.hub.tokens[key] -= 1
            gone = self.hub.tokens[key] == 0
            if gone:
                del self.hub.tokens[key]
        if gone:
            self._live_event(key, False)

    def subscribe_liveliness(self, key_expr: str, callback: LivelinessCallback, history: bool = True) -> None:
        with self.hub.lock:
            self.hub.live_subscribers.append((key_expr, callback))
            current = [k for k in self.hub.tokens if key_matches(key_expr, k)] if history else []
        for k in current:
            callback(k, True)

    def alive(self, key_expr: str, timeout_s: float = 1.0) -> list[str]:
        with self.hub.lock:
            return sorted(k for k in self.hub.tokens if key_matches(key_expr, k))

    def declare_queryable(self, key: str, handler: QueryHandler) -> None:
        with self.hub.lock:
            self.hub.queryables.append((key, handler))

    def query(self, selector: str, payload: bytes = b"", timeout_s: float = 5.0) -> list[tuple[str, bytes]]:
        with self.hub.lock:
            handlers = [h for kx, h in self.hub.queryables if key_matches(kx, selector) or key_matches(selector, kx)]
        out: list[tuple[str, bytes]] = []
        for h in handlers:
            out.extend(h(selector, payload))
        return out

    def close(self) -> None:
        if self._closed:
            return
        for key in list(self._my_tokens):
            self.undeclare_token(key)
        self._closed = True


def bus_connected(bus: Any) -> bool:
    """``bus.connected()`` for a bus that has it (Zenoh, in-process), else True."""
    fn = getattr(bus, "connected", None)
    return bool(fn()) if callable(fn) else True


def bus_link_losses(bus: Any) -> int:
    """How often the bus lost its router link (0 for a bus that cannot tell)."""
    return int(getattr(bus, "link_losses", 0))


def open_bus(connect: Iterable[str], name: str, config_file: str | None = None) -> ZenohBus:
    """Open a client session to the given router endpoint(s)."""
    return ZenohBus(BusConfig.client(*connect, config_file=config_file), name=name)
