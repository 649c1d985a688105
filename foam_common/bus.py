"""Zenoh sessions and typed publish/subscribe over the codec.

Every program opens its session the same way (:func:`add_session_args`,
:func:`open_session`) in one of three roles:

- ``router``: the process *is* the Zenoh router (an embedded router: nothing else
  has to run). ``foam up``, ``foam demo`` and ``foam router`` use it.
- ``peer``: talks to peers and routers it connects to or that connect to it.
- ``client`` (the services' default): connects to a router, by default the embedded
  one on ``tcp/127.0.0.1:7447``.

Multicast scouting is off unless asked for: endpoints are explicit, so nothing
leaks onto a shared Wi-Fi by accident.

Callbacks decode and store, nothing more: no blocking and no Zenoh calls there.
A control loop reads the newest value from a :class:`Latest` slot.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any, Generic, TypeVar

import zenoh

from foam_common.codec import DecodeError, decode, encode
from foam_common.config import ConfigError, FoamConfig, ZenohConfig, load_config
from foam_common.keys import Keys
from foam_common.runtime import Counters, RateLimitedLog, now_ns

log = logging.getLogger(__name__)
T = TypeVar("T")

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
_zenoh_log_initialised = False


def zenoh_config(zc: ZenohConfig) -> zenoh.Config:
    """A zenoh.Config for one of the three roles."""
    global _zenoh_log_initialised
    if not _zenoh_log_initialised:
        zenoh.init_log_from_env_or("error")
        _zenoh_log_initialised = True
    conf = zenoh.Config.from_file(zc.config_file) if zc.config_file else zenoh.Config()
    conf.insert_json5("mode", json.dumps(zc.mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(zc.multicast_scouting))
    if zc.listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(zc.listen)))
    connect = list(zc.connect or ([] if zc.config_file or zc.mode == "router"
                                  else [DEFAULT_ENDPOINT]))
    connect = [e for e in connect if e not in zc.listen]  # a router does not dial itself
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    if zc.username:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(zc.username))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(_password(zc)))
    if zc.mode != "router" or connect:
        # keep retrying a router that is down or restarting instead of giving up (a
        # vehicle's router too, dialling the ground station's)
        conf.insert_json5("connect/exit_on_failure", "false")
        conf.insert_json5("connect/timeout_ms", "2000")
    return conf


def _password(zc: ZenohConfig) -> str:
    if not zc.password_file:
        raise ConfigError(f"zenoh.username = {zc.username!r} needs zenoh.password_file")
    try:
        return open(zc.password_file).read().strip()
    except OSError as exc:
        raise ConfigError(f"zenoh.password_file = {zc.password_file!r}: {exc.strerror}") from None


def open_session(zc: ZenohConfig) -> zenoh.Session:
    log.info("zenoh: opening a %s session (listen %s, connect %s%s)", zc.mode,
             list(zc.listen) or "-", list(zc.connect) or zc.config_file or DEFAULT_ENDPOINT,
             f", user {zc.username}" if zc.username else "")
    return zenoh.open(zenoh_config(zc))


def free_endpoint(host: str = "127.0.0.1") -> str:
    """A TCP endpoint on a port free now (for routers started on one machine)."""
    import socket

    with socket.socket() as sock:
        sock.bind((host, 0))
        return f"tcp/{host}:{sock.getsockname()[1]}"


def router_config(listen: Sequence[str] = (DEFAULT_ENDPOINT,), connect: Sequence[str] = ()
                  ) -> ZenohConfig:
    return ZenohConfig(mode="router", listen=tuple(listen), connect=tuple(connect))


# ---------------------------------------------------------------- command line


def add_session_args(p: argparse.ArgumentParser) -> None:
    """The flags every program shares."""
    g = p.add_argument_group("zenoh session")
    g.add_argument("--mode", choices=("router", "peer", "client"),
                   help="session role (env FOAM_ZENOH_MODE; default client)")
    g.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help=f"endpoint to connect to, repeatable (env FOAM_ZENOH_CONNECT; "
                        f"default {DEFAULT_ENDPOINT})")
    g.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="endpoint to listen on, repeatable (env FOAM_ZENOH_LISTEN)")
    g.add_argument("--zenoh-config", metavar="FILE", help="a zenoh JSON5 config file")
    c = p.add_argument_group("configuration")
    c.add_argument("--config", metavar="FILE", help="TOML configuration (env FOAM_CONFIG)")
    c.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="override one setting, repeatable")
    c.add_argument("--vehicle-id", help="vehicle id namespacing the keys (env FOAM_VEHICLE_ID)")
    c.add_argument("--log-level", default="INFO", help="DEBUG, INFO, WARNING, ERROR")


def config_from_args(args: argparse.Namespace, extra: Sequence[str] = ()) -> FoamConfig:
    """Load the layered config; the session flags are the highest layer."""
    overrides = list(args.set or ())
    if args.mode:
        overrides.append(f"zenoh.mode={args.mode}")
    if args.connect:
        overrides.append(f"zenoh.connect={','.join(args.connect)}")
    if args.listen:
        overrides.append(f"zenoh.listen={','.join(args.listen)}")
    if args.zenoh_config:
        overrides.append(f"zenoh.config_file={args.zenoh_config}")
    if args.vehicle_id:
        overrides.append(f"vehicle_id={args.vehicle_id}")
    return load_config(args.config, [*overrides, *extra])


def session_error(cfg: FoamConfig, exc: Exception) -> str:
    """Why a session did not open, in one line, with what to do."""
    where = ", ".join(cfg.zenoh.connect) or cfg.zenoh.config_file or DEFAULT_ENDPOINT
    return (f"cannot open a Zenoh {cfg.zenoh.mode} session ({where}): "
            f"{str(exc).split(' at /')[0]}. Is the router running (foam router)?")


def exit_on_config_error(fn: Callable[[], T]) -> T:
    """Run ``fn``; a ConfigError ends the program with its message and status 2."""
    try:
        return fn()
    except ConfigError as exc:
        raise SystemExit(f"configuration error: {exc}") from None


# ---------------------------------------------------------------- typed pub/sub


class Latest(Generic[T]):
    """The newest decoded value on a key, with when it arrived. Thread-safe, non-blocking.

    ``arrived_ns`` is the wall clock (to compare with stamps from other processes);
    :attr:`age_s` is measured on the monotonic clock, so a step of the wall clock (NTP, a
    GPS time fix) can neither make a stale value look fresh nor a fresh one stale."""

    def __init__(self, wake: threading.Event | None = None) -> None:
        self._lock = threading.Lock()
        self._value: T | None = None
        self._arrived_ns = 0
        self._arrived_mono_ns = 0
        self._version = 0
        self._taken = 0
        self.new = threading.Event()
        self._wake = wake  # shared by several slots: wait for whichever changes first

    def put(self, value: T, arrived_ns: int) -> None:
        with self._lock:
            self._value, self._arrived_ns = value, arrived_ns
            self._arrived_mono_ns = time.monotonic_ns()
            self._version += 1
        self.new.set()
        if self._wake is not None:
            self._wake.set()

    def get(self) -> T | None:
        with self._lock:
            return self._value

    def take(self) -> tuple[T | None, int]:
        """The value and a version number that grows with every put."""
        with self._lock:
            return self._value, self._version

    def wait_newest(self, timeout_s: float, counters: Counters | None = None) -> T | None:
        """Block up to ``timeout_s`` for a value not taken yet; the newest one wins and the
        ones it superseded are counted as dropped."""
        if not self.new.wait(timeout_s):
            return None
        self.new.clear()  # before taking: a value arriving now sets it again
        with self._lock:
            value, version = self._value, self._version
            skipped, self._taken = version - self._taken - 1, version
        if counters is not None and skipped > 0:
            counters.add("dropped", skipped)
        return value

    @property
    def arrived_ns(self) -> int:
        with self._lock:
            return self._arrived_ns

    @property
    def age_s(self) -> float:
        """Seconds since the newest value arrived (monotonic); inf before the first."""
        with self._lock:
            if not self._version:
                return float("inf")
            return (time.monotonic_ns() - self._arrived_mono_ns) / 1e9


def _in_order(callback: Callable[[zenoh.Sample], None]) -> zenoh.handlers.Callback:
    """Run a subscriber's callback on the thread that receives the data. zenoh-python's
    default runs each subscriber's callbacks on a thread of its own, so samples on two
    keys could be handled in another order than they arrived: a planner could see a tick's
    state before that tick's occupancy. Our callbacks only decode and store."""
    return zenoh.handlers.Callback(callback, indirect=False)


class Bus:
    """A session plus the declarations of one program, undeclared together on close."""

    def __init__(self, session: zenoh.Session, keys: Keys, service: str,
                 counters: Counters | None = None) -> None:
        self.session, self.keys, self.service = session, keys, service
        self.counters = counters or Counters()
        self._decls: list[Any] = []
        self.publishers: list[Publisher] = []
        # the key expressions declared, for the status reply (checked against the manifests)
        self.declared: dict[str, list[str]] = {"publishes": [], "subscribes": []}
        self._rlog = RateLimitedLog(logging.getLogger(f"foam.{service}"))
        self._closed = False

    @classmethod
    def open(cls, cfg: FoamConfig, service: str, counters: Counters | None = None) -> Bus:
        return cls(open_session(cfg.zenoh), Keys(cfg.vehicle_id), service, counters)

    @classmethod
    def open_or_exit(cls, cfg: FoamConfig, program: str, service: str,
                     counters: Counters | None = None) -> Bus:
        """:meth:`open`, or end the program with one line saying why: a client fails at
        once without a router, and a traceback would bury that."""
        try:
            return cls.open(cfg, service, counters)
        except zenoh.ZError as exc:
            raise SystemExit(f"{program}: {session_error(cfg, exc)}") from None

    # publishing
    def publisher(self, key: str, express: bool = True, lossless: bool = False) -> Publisher:
        """Live streams drop what a congested link cannot carry (the newest wins);
        ``lossless`` blocks instead, for data that must all arrive (a replayed log)."""
        cc = zenoh.CongestionControl.BLOCK if lossless else zenoh.CongestionControl.DROP
        pub = self.session.declare_publisher(key, congestion_control=cc, express=express)
        self._decls.append(pub)
        self.declared["publishes"].append(key)
        self.publishers.append(Publisher(pub, self.counters))
        return self.publishers[-1]

    # subscribing
    def subscribe(self, key: str, cls: type[T], on_message: Callable[[T, int], None]) -> None:
        """Decode every sample on ``key`` as ``cls`` and hand it over with its arrival time.

        Malformed samples are logged (rate-limited), counted as rejected and dropped.
        """
        self.subscribe_each(key, cls, lambda _key, msg, t: on_message(msg, t))

    def subscribe_each(self, key: str, cls: type[T], on_message: Callable[[str, T, int], None],
                       accept: Callable[[str], bool] | None = None) -> None:
        """:meth:`subscribe` to a key expression, each sample handed over with its key;
        a sample whose key ``accept`` refuses is ignored before it is decoded."""
        def callback(sample: zenoh.Sample) -> None:
            if accept is not None and not accept(str(sample.key_expr)):
                return
            arrived = now_ns()
            try:
                msg = decode(sample.payload.to_bytes(), cls)
            except DecodeError as exc:
                self.counters.add("rejected")
                self._rlog.warning(f"bad:{key}", "rejected a sample on %s: %s", key, exc)
                return
            self.counters.add("received")
            try:
                on_message(str(sample.key_expr), msg, arrived)
            except Exception:  # a bug in a handler must not kill Zenoh's thread
                self.counters.add("handler_errors")
                logging.getLogger(f"foam.{self.service}").exception("handler for %s failed", key)

        self._decls.append(self.session.declare_subscriber(key, _in_order(callback)))
        self.declared["subscribes"].append(key)

    def subscribe_raw(self, key_expr: str, on_sample: Callable[[str, bytes, int], None]) -> None:
        """Every sample on ``key_expr`` undecoded: (key, payload, arrival ns). For tools
        that keep envelopes as they are (the recorder); the callback must not block."""
        def callback(sample: zenoh.Sample) -> None:
            on_sample(str(sample.key_expr), sample.payload.to_bytes(), now_ns())

        self._decls.append(self.session.declare_subscriber(key_expr, _in_order(callback)))
        self.declared["subscribes"].append(key_expr)

    def latest(self, key: str, cls: type[T], wake: threading.Event | None = None) -> Latest[T]:
        slot: Latest[T] = Latest(wake)
        self.subscribe(key, cls, slot.put)
        return slot

    # presence and introspection
    def announce(self, status: Callable[[], dict[str, Any]]) -> None:
        """Answer status queries with JSON, then hold the liveliness token: whoever sees the
        token can query the status (the queryable is declared first, on the same link)."""

        def on_query(query: zenoh.Query) -> None:
            body = {"service": self.service, "vehicle_id": self.keys.vid,
                    "counters": self.counters.snapshot(),
                    "outputs_matched": all(p.has_subscribers for p in self.publishers),
                    **{k: sorted(set(v)) for k, v in self.declared.items()}, **status()}
            query.reply(self.keys.status(self.service), json.dumps(body, default=str).encode())

        self._decls.append(self.session.declare_queryable(self.keys.status(self.service),
                                                          on_query))
        self._decls.append(self.session.liveliness().declare_token(self.keys.health(self.service)))

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for d in reversed(self._decls):
            with contextlib.suppress(Exception):  # already gone with a dead router
                d.undeclare()
        self._decls.clear()
        self.session.close()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class Publisher:
    """Publishes messages through the codec and counts them."""

    def __init__(self, pub: zenoh.Publisher, counters: Counters) -> None:
        self._pub, self._counters = pub, counters

    def put(self, msg: Any) -> None:
        self._pub.put(encode(msg))
        self._counters.add("published")

    def put_raw(self, payload: bytes) -> None:
        """An envelope already encoded (a replay of what was received)."""
        self._pub.put(payload)
        self._counters.add("published")

    @property
    def has_subscribers(self) -> bool:
        """Whether Zenoh knows a matching subscriber (a client drops puts until it does)."""
        return bool(self._pub.matching_status.matching)


def query_status(session: zenoh.Session, keys: Keys, timeout_s: float = 2.0) -> list[dict]:
    """Every live service's status (its reply to the status query)."""
    out = []
    for reply in session.get(keys.status_all, timeout=timeout_s):
        if reply.ok is not None:
            try:
                out.append(json.loads(reply.ok.payload.to_bytes()))
            except ValueError:
                continue
    return sorted(out, key=lambda d: d.get("service", ""))


def live_services(session: zenoh.Session, keys: Keys, timeout_s: float = 2.0) -> list[str]:
    names = []
    for reply in session.liveliness().get(keys.health_all, timeout=timeout_s):
        if reply.ok is not None:
            names.append(str(reply.ok.key_expr).rsplit("/", 1)[-1])
    return sorted(names)
