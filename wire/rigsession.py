"""Sessions of the rig link (qcr2): keys, the handshake and replay refusal, at both ends. Pure.

No socket, no clock, no file: datagrams and times in, decisions out (docs/rig-protocol.md
§Sessions). With K the shared key (wire.rigkey), Ns and Na fresh random nonces:

    server (ServerSession)                          agent (AgentSessions)
    HelloRequest(Ns), tagged under request_key(K)  ->  an offer: Na, S = session_key(K, Ns, Na)
                                                   <-  Hello(session_id(S), Na), tagged under S
    Command(session_id(S), seq), tagged under S    ->  the first opens S (replacing the old one)
                                                   <-  Sample(session_id(S), seq), under S

A replayed hello request gets a fresh Na, so a new session key no captured datagram was
tagged under; a replayed command or sample is older than the newest one its session
accepted (SeqWindow), or of a session the receiver no longer holds. Every refused datagram
comes back as Refused with one of REASONS, for the caller to count.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
from collections.abc import Callable
from dataclasses import dataclass, field

from wire import qcr2 as rp

KEY_SIZE = 32
"""Bytes of the shared key (wire.rigkey stores it as 64 hex digits)."""
REASONS = ("garbage", "unauthenticated", "wrong_session", "old")
"""Why a datagram is refused: it does not decode (or is not for this end); its tag does not
match; its session is not open here; its sequence number is not newer than the newest one
its session accepted (late, duplicated or replayed)."""
SESSION_SPAN = 2**31 - 1
"""Sequence numbers one session may use after its first: past them it accepts nothing more
(at 1 kHz, 24.8 days; the server opens a session per run). Serial arithmetic would
otherwise see a capture from 2^31 datagrams ago as new again."""
MAX_OFFERS = 4
"""Sessions an agent offers and keeps waiting for their first command; a fifth drops the
oldest."""
OFFER_TTL_NS = 10_000_000_000
"""How long an offer waits for its first command [ns] after the last request for it."""


def _hmac(key: bytes, data: bytes) -> bytes:
    return hmac.new(key, data, hashlib.sha256).digest()


def _check(value: object, name: str, size: int) -> bytes:
    if not isinstance(value, bytes) or len(value) != size:
        raise ValueError(f"{name} must be {size} bytes")
    return value


def request_key(key: bytes) -> bytes:
    """The mac key of hello requests: HMAC-SHA256(K, "qcr2 hello request")."""
    return _hmac(_check(key, "key", KEY_SIZE), b"qcr2 hello request")


def session_key(key: bytes, server_nonce: bytes, agent_nonce: bytes) -> bytes:
    """The mac key of a session: HMAC-SHA256(K, "qcr2 session" | Ns | Na)."""
    _check(server_nonce, "server_nonce", rp.NONCE_SIZE)
    _check(agent_nonce, "agent_nonce", rp.NONCE_SIZE)
    return _hmac(_check(key, "key", KEY_SIZE), b"qcr2 session" + server_nonce + agent_nonce)


def session_id(key: bytes) -> int:
    """A session's id: HMAC-SHA256(S, "qcr2 session id")'s first 8 bytes as a little-endian
    uint64 (1 if that is 0: 0 marks a hello request). Public, one-way: it tells nothing of S."""
    raw = _hmac(_check(key, "session key", 32), b"qcr2 session id")[:8]
    return int.from_bytes(raw, "little") or 1


@dataclass(frozen=True)
class Refused:
    """A datagram refused: ``reason`` one of REASONS, ``detail`` the decoder's words."""

    reason: str
    detail: str


@dataclass
class SeqWindow:
    """The sequence numbers one session accepted: each must be newer (rigprotocol.seq_newer)
    than the newest, and at most SESSION_SPAN after the first."""

    first: int | None = None
    newest: int | None = None

    def accept(self, seq: int) -> bool:
        if self.first is None or self.newest is None:
            self.first = self.newest = seq
            return True
        if not rp.seq_newer(seq, self.newest) or (seq - self.first) % 2**32 > SESSION_SPAN:
            return False
        self.newest = seq
        return True


def _refusal(exc: rp.RigProtocolError) -> Refused:
    reason = ("unauthenticated" if isinstance(exc, rp.UnauthenticatedError)
              else "wrong_session" if isinstance(exc, rp.UnknownSessionError) else "garbage")
    return Refused(reason, str(exc))


class ServerSession:
    """The server's end of one session: asks for it, then tags commands and checks samples.

    ``nonce``: the server nonce (fresh random bytes unless a test gives its own).
    """

    def __init__(self, key: bytes, nonce: bytes | None = None) -> None:
        self._key = _check(key, "key", KEY_SIZE)
        self.nonce = secrets.token_bytes(rp.NONCE_SIZE) if nonce is None else nonce
        _check(self.nonce, "nonce", rp.NONCE_SIZE)
        self._request_key = request_key(key)
        self.id: int | None = None
        """The session's id once a hello opened it."""
        self._session_key: bytes | None = None
        self._window = SeqWindow()

    def request(self, seq: int, timestamp_ns: int) -> bytes:
        """The hello request datagram (the same nonce every time: resends are one request)."""
        return rp.encode(rp.HelloRequest(seq=seq, timestamp_ns=timestamp_ns, nonce=self.nonce),
                         self._request_key)

    def seal(self, command: rp.Command) -> bytes:
        """The command's datagram, tagged under the session key (open sessions only)."""
        if self._session_key is None or command.session != self.id:
            raise ValueError(f"session {command.session} is not open here")
        return rp.encode(command, self._session_key)

    def _key_of(self, message: rp.Message) -> bytes | None:
        if isinstance(message, rp.Hello):
            if self._session_key is None:
                return session_key(self._key, self.nonce, message.nonce)
            return self._session_key if message.session == self.id else None
        if isinstance(message, rp.Sample):
            return self._session_key if message.session == self.id else None
        raise rp.RigProtocolError(f"a server takes samples and hellos, got a "
                                  f"{type(message).__name__}")

    def receive(self, data: bytes) -> rp.Hello | rp.Sample | Refused:
        """The hello or sample in ``data`` if it is authentic, of this session and new."""
        try:
            message = rp.decode(data, self._key_of)
        except rp.RigProtocolError as exc:
            return _refusal(exc)
        assert isinstance(message, rp.Hello | rp.Sample)  # _key_of refused the others
        if self._session_key is None:
            assert isinstance(message, rp.Hello)  # a sample had no key yet
            key = session_key(self._key, self.nonce, message.nonce)
            if session_id(key) != message.session:
                return Refused("garbage", "a hello whose session id is not its nonces'")
            self.id, self._session_key = message.session, key
        if not self._window.accept(message.seq):
            return Refused("old", f"seq {message.seq} is not newer than {self._window.newest}")
        return message


@dataclass
class _Session:
    id: int
    key: bytes
    window: SeqWindow = field(default_factory=SeqWindow)


@dataclass(frozen=True)
class Offered:
    """A hello request to answer: send a Hello of this session with this nonce."""

    session: int
    nonce: bytes


@dataclass(frozen=True)
class Accepted:
    """A command to apply. ``opened``: it opened that session; ``replaced``: the session it
    replaced (None when none was open, or the command continues the open one)."""

    command: rp.Command
    opened: int | None = None
    replaced: int | None = None


class AgentSessions:
    """The agent's sessions: the one open session it drives for, and the offers it made.

    Only the first authenticated command of an offered session replaces the open one: a
    replayed or forged hello request makes an offer, never a change. ``random_bytes`` gives
    the agent nonces (secrets.token_bytes unless a test gives its own).
    """

    def __init__(self, key: bytes,
                 random_bytes: Callable[[int], bytes] = secrets.token_bytes) -> None:
        self._key = _check(key, "key", KEY_SIZE)
        self._request_key = request_key(key)
        self._random = random_bytes
        self.open: _Session | None = None
        self._offers: dict[bytes, tuple[int, bytes, _Session]] = {}
        """server nonce -> (made at [ns], agent nonce, the offered session), oldest first."""

    @property
    def open_id(self) -> int | None:
        return None if self.open is None else self.open.id

    def _offered(self, session: int) -> tuple[bytes, _Session] | None:
        for server_nonce, (_, _, offer) in self._offers.items():
            if offer.id == session:
                return server_nonce, offer
        return None

    def _key_of(self, message: rp.Message) -> bytes | None:
        if isinstance(message, rp.HelloRequest):
            return self._request_key
        if isinstance(message, rp.Command):
            if self.open is not None and message.session == self.open.id:
                return self.open.key
            found = self._offered(message.session)
            return None if found is None else found[1].key
        raise rp.RigProtocolError(f"an agent takes commands and hello requests, got a "
                                  f"{type(message).__name__}")

    def receive(self, data: bytes, now_ns: int) -> Accepted | Offered | Refused:
        """What to do with one datagram arriving at ``now_ns`` (any monotonic clock, [ns])."""
        for server_nonce, (made, _, _) in list(self._offers.items()):
            if now_ns - made > OFFER_TTL_NS:
                del self._offers[server_nonce]
        try:
            message = rp.decode(data, self._key_of)
        except rp.RigProtocolError as exc:
            return _refusal(exc)
        if isinstance(message, rp.HelloRequest):
            return self._offer(message.nonce, now_ns)
        assert isinstance(message, rp.Command)  # _key_of refused the others
        if self.open is not None and message.session == self.open.id:
            if not self.open.window.accept(message.seq):
                return Refused("old", f"seq {message.seq} is not newer than "
                               f"{self.open.window.newest}")
            return Accepted(message)
        found = self._offered(message.session)
        assert found is not None  # _key_of gave its key
        server_nonce, offer = found
        del self._offers[server_nonce]  # a replayed request now gets a fresh nonce
        offer.window.accept(message.seq)
        replaced, self.open = self.open_id, offer
        return Accepted(message, opened=offer.id, replaced=replaced)

    def _offer(self, server_nonce: bytes, now_ns: int) -> Offered:
        if server_nonce in self._offers:  # a resent request: the same offer again, waiting
            _, agent_nonce, offer = self._offers.pop(server_nonce)  # anew from now
            self._offers[server_nonce] = (now_ns, agent_nonce, offer)
            return Offered(offer.id, agent_nonce)
        agent_nonce = self._random(rp.NONCE_SIZE)
        key = session_key(self._key, server_nonce, agent_nonce)
        offer = _Session(session_id(key), key)
        while len(self._offers) >= MAX_OFFERS:
            del self._offers[next(iter(self._offers))]
        self._offers[server_nonce] = (now_ns, agent_nonce, offer)
        return Offered(offer.id, agent_nonce)

    def seal(self, message: rp.Sample | rp.Hello) -> bytes:
        """The datagram of a sample or hello of the open session or an offer."""
        if self.open is not None and message.session == self.open.id:
            return rp.encode(message, self.open.key)
        found = self._offered(message.session)
        if found is None:
            raise ValueError(f"session {message.session} is neither open nor offered")
        return rp.encode(message, found[1].key)
