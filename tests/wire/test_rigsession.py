"""Sessions of the rig link (wire/rigsession.py), both ends in memory on a fake clock: the
handshake, tags, replays, foreign senders, offers, sequence windows across the wrap."""

from __future__ import annotations

import itertools
from collections.abc import Callable

import pytest
from hypothesis import given
from hypothesis import strategies as st

from wire import qcr2 as rp
from wire.rigsession import (
    MAX_OFFERS,
    OFFER_TTL_NS,
    SESSION_SPAN,
    Accepted,
    AgentSessions,
    Offered,
    Refused,
    SeqWindow,
    ServerSession,
    request_key,
    session_id,
    session_key,
)

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
CHANNELS = ("force", "zsusp")


def counter_nonces() -> Callable[[int], bytes]:
    """Agent nonces 1, 2, 3, … (16 bytes each): reproducible, and never the same twice."""
    numbers = itertools.count(1)
    return lambda n: next(numbers).to_bytes(n, "little")


def hello(session: int, nonce: bytes, seq: int = 0) -> rp.Hello:
    return rp.Hello(seq=seq, timestamp_ns=0, session=session, nonce=nonce, agent="virtual",
                    channels=CHANNELS, adc_bits=16, adc_range_V=10.0)


def command(server: ServerSession, seq: int, duty: float = 1.0) -> bytes:
    assert server.id is not None
    return server.seal(rp.Command(seq=seq, timestamp_ns=seq, session=server.id, duty=duty,
                                  enable=True, estop=False, watchdog_ms=50))


def sample(session: int, seq: int) -> rp.Sample:
    return rp.Sample(seq=seq, timestamp_ns=0, session=session, command_seq=0, counts=(1, 2))


def open_session(agent: AgentSessions, key: bytes = KEY, now: int = 0,
                 first_seq: int = 2) -> tuple[ServerSession, Accepted]:
    """A server's handshake with ``agent``: request, hello, first command (seq first_seq)."""
    server = ServerSession(key)
    offered = agent.receive(server.request(first_seq - 1, 0), now)
    assert isinstance(offered, Offered)
    got = server.receive(agent.seal(hello(offered.session, offered.nonce)))
    assert isinstance(got, rp.Hello) and server.id == offered.session
    accepted = agent.receive(command(server, first_seq), now)
    assert isinstance(accepted, Accepted) and accepted.opened == server.id
    return server, accepted


def refused(decision: object) -> str:
    assert isinstance(decision, Refused), decision
    return decision.reason


# --- keys ----------------------------------------------------------------------------------


def test_keys_are_distinct_per_nonce_and_refuse_bad_sizes() -> None:
    a, b = bytes(16), bytes([1]) + bytes(15)
    assert session_key(KEY, a, b) != session_key(KEY, b, a) != session_key(OTHER_KEY, b, a)
    assert request_key(KEY) != request_key(OTHER_KEY)
    assert session_id(session_key(KEY, a, b)) != session_id(session_key(KEY, b, a))
    with pytest.raises(ValueError, match="key must be 32 bytes"):
        request_key(KEY[:31])
    with pytest.raises(ValueError, match="server_nonce must be 16 bytes"):
        session_key(KEY, bytes(15), b)
    with pytest.raises(ValueError, match="key must be 32 bytes"):
        AgentSessions(b"short")


# --- the handshake and a session ---------------------------------------------------------


def test_handshake_commands_and_samples_round_trip() -> None:
    agent = AgentSessions(KEY, counter_nonces())
    server, first = open_session(agent)
    assert (first.command.duty, first.replaced, agent.open_id) == (1.0, None, server.id)
    for seq in range(3, 10):
        got = agent.receive(command(server, seq, duty=-0.5), seq)
        assert isinstance(got, Accepted) and got.opened is None and got.command.seq == seq
        answer = server.receive(agent.seal(sample(agent.open_id or 0, seq)))
        assert isinstance(answer, rp.Sample) and answer.seq == seq


def test_a_resent_request_gets_the_same_offer_and_the_server_takes_it_again() -> None:
    agent = AgentSessions(KEY, counter_nonces())
    server = ServerSession(KEY)
    first = agent.receive(server.request(1, 0), 0)
    again = agent.receive(server.request(2, 0), 1)
    assert first == again and isinstance(first, Offered)
    assert isinstance(server.receive(agent.seal(hello(first.session, first.nonce, 0))), rp.Hello)
    assert isinstance(server.receive(agent.seal(hello(first.session, first.nonce, 1))), rp.Hello)
    assert refused(server.receive(agent.seal(hello(first.session, first.nonce, 1)))) == "old"


def test_replayed_commands_of_the_open_session_are_old() -> None:
    agent = AgentSessions(KEY, counter_nonces())
    server, _ = open_session(agent)
    datagrams = [command(server, seq) for seq in range(3, 8)]
    for data in datagrams:
        assert isinstance(agent.receive(data, 0), Accepted)
    for data in datagrams:  # a replay, in order or not
        assert refused(agent.receive(data, 0)) == "old"
    assert refused(agent.receive(datagrams[2], 0)) == "old"
    assert isinstance(agent.receive(command(server, 8), 0), Accepted)


def test_a_replayed_hello_request_makes_an_offer_and_disturbs_nothing() -> None:
    agent = AgentSessions(KEY, counter_nonces())
    server, _ = open_session(agent)
    request = server.request(1, 0)  # the very request that opened the session
    replay = agent.receive(request, 0)
    assert isinstance(replay, Offered) and replay.session != server.id  # a fresh agent nonce
    assert agent.open_id == server.id
    assert isinstance(agent.receive(command(server, 3), 0), Accepted)  # the run goes on
    # the recorded first command names the old session: old, never an opening
    assert refused(agent.receive(command(server, 2), 0)) == "old"


def test_a_recorded_session_cannot_drive_after_a_new_one_opened() -> None:
    agent = AgentSessions(KEY, counter_nonces())
    old, _ = open_session(agent)
    recorded = [old.request(1, 0)] + [command(old, seq) for seq in range(2, 12)]
    for data in recorded[2:]:
        agent.receive(data, 0)
    new, accepted = open_session(agent, now=1)
    assert accepted.replaced == old.id and agent.open_id == new.id
    reasons = [agent.receive(data, 2) for data in recorded]
    assert isinstance(reasons[0], Offered) and reasons[0].session not in (old.id, new.id)
    assert {refused(r) for r in reasons[1:]} == {"wrong_session"}
    assert agent.open_id == new.id
    assert isinstance(agent.receive(command(new, 3), 3), Accepted)


def test_only_the_first_command_of_an_offer_opens_it() -> None:
    agent = AgentSessions(KEY, counter_nonces())
    running, _ = open_session(agent)
    other = ServerSession(KEY)
    offer = agent.receive(other.request(1, 0), 0)
    assert isinstance(offer, Offered) and agent.open_id == running.id  # an offer only
    other.receive(agent.seal(hello(offer.session, offer.nonce)))
    opened = agent.receive(command(other, 5), 0)
    assert isinstance(opened, Accepted) and (opened.opened, opened.replaced) == (
        other.id, running.id)
    assert refused(agent.receive(command(running, 3), 0)) == "wrong_session"


# --- foreign senders -----------------------------------------------------------------------


def test_without_the_key_nothing_is_accepted() -> None:
    agent = AgentSessions(KEY, counter_nonces())
    running, _ = open_session(agent)
    assert running.id is not None
    forger = ServerSession(OTHER_KEY)
    assert refused(agent.receive(forger.request(1, 0), 0)) == "unauthenticated"
    fake = rp.Command(seq=100, timestamp_ns=0, session=running.id, duty=1.0, enable=True,
                      estop=False, watchdog_ms=1000)
    assert refused(agent.receive(rp.encode(fake, OTHER_KEY), 0)) == "unauthenticated"
    assert refused(agent.receive(rp.encode(fake, request_key(KEY)), 0)) == "unauthenticated"
    for session in (1, running.id + 1, 2**64 - 1):
        guess = rp.Command(seq=100, timestamp_ns=0, session=session, duty=1.0, enable=True,
                           estop=False, watchdog_ms=1000)
        assert refused(agent.receive(rp.encode(guess, OTHER_KEY), 0)) == "wrong_session"
    assert refused(agent.receive(b"QCR1" + bytes(40), 0)) == "garbage"
    assert refused(agent.receive(agent.seal(sample(running.id, 50)), 0)) == "garbage"
    assert agent.open_id == running.id
    assert isinstance(agent.receive(command(running, 3), 0), Accepted)


@given(st.integers(0, 8 * 52 - 1))
def test_a_flipped_bit_anywhere_in_a_command_is_refused(bit: int) -> None:
    agent = AgentSessions(KEY, counter_nonces())
    server, _ = open_session(agent)
    data = bytearray(command(server, 3))
    data[bit // 8] ^= 1 << (bit % 8)
    assert refused(agent.receive(bytes(data), 0)) in ("garbage", "unauthenticated",
                                                      "wrong_session")
    assert agent.open_id == server.id
    assert isinstance(agent.receive(command(server, 3), 0), Accepted)  # seq 3 still new


@given(st.integers(0, 8 * 60 - 1))
def test_a_flipped_bit_in_a_hello_request_gets_no_offer(bit: int) -> None:
    agent = AgentSessions(KEY, counter_nonces())
    data = bytearray(ServerSession(KEY).request(1, 0))
    data[bit // 8] ^= 1 << (bit % 8)
    assert refused(agent.receive(bytes(data), 0)) in ("garbage", "unauthenticated")


def test_the_server_refuses_foreign_hellos_and_samples() -> None:
    agent = AgentSessions(KEY, counter_nonces())
    server = ServerSession(KEY)
    other = ServerSession(KEY)
    elsewhere = agent.receive(other.request(1, 0), 0)  # an offer made for another server
    assert isinstance(elsewhere, Offered)
    foreign = agent.seal(hello(elsewhere.session, elsewhere.nonce))
    assert refused(server.receive(foreign)) == "unauthenticated"  # not under our nonce
    assert refused(server.receive(agent.seal(sample(elsewhere.session, 1)))) == "wrong_session"
    assert server.id is None
    ours = agent.receive(server.request(1, 0), 0)
    assert isinstance(ours, Offered)
    assert isinstance(server.receive(agent.seal(hello(ours.session, ours.nonce, 5))), rp.Hello)
    assert refused(server.receive(foreign)) == "wrong_session"
    assert refused(server.receive(agent.seal(sample(ours.session, 5)))) == "old"
    assert isinstance(server.receive(agent.seal(sample(ours.session, 6))), rp.Sample)
    assert refused(server.receive(command(server, 7))) == "garbage"  # a server takes no command
    forged = rp.encode(sample(ours.session, 9), OTHER_KEY)
    assert refused(server.receive(forged)) == "unauthenticated"
    with pytest.raises(ValueError, match="not open"):
        other.seal(rp.Command(seq=1, timestamp_ns=0, session=1, duty=0.0, enable=False,
                              estop=False, watchdog_ms=1))


# --- offers on a fake clock -----------------------------------------------------------------


def test_offers_expire_and_are_bounded() -> None:
    agent = AgentSessions(KEY, counter_nonces())
    servers = [ServerSession(KEY) for _ in range(MAX_OFFERS + 1)]
    for s in servers:
        o = agent.receive(s.request(1, 0), 0)
        assert isinstance(o, Offered)
        assert isinstance(s.receive(agent.seal(hello(o.session, o.nonce))), rp.Hello)
    # the fifth request dropped the oldest offer
    assert refused(agent.receive(command(servers[0], 2), 0)) == "wrong_session"
    assert isinstance(agent.receive(command(servers[1], 2), OFFER_TTL_NS), Accepted)
    assert refused(agent.receive(command(servers[2], 2), OFFER_TTL_NS + 1)) == "wrong_session"


# --- sequence numbers ---------------------------------------------------------------------


def test_the_window_across_the_wrap_and_its_span() -> None:
    window = SeqWindow()
    first = 2**32 - 3
    assert window.accept(first)
    assert [window.accept(s) for s in (2**32 - 2, 2**32 - 1, 0, 1)] == [True] * 4
    assert not window.accept(2**32 - 1) and not window.accept(1) and not window.accept(first)
    assert window.accept(5)
    late = SeqWindow(first=0, newest=SESSION_SPAN - 1)
    assert late.accept(SESSION_SPAN)
    assert not late.accept(SESSION_SPAN + 1)  # past the span: refused though "newer"


def test_a_session_opened_near_the_wrap_accepts_across_it() -> None:
    agent = AgentSessions(KEY, counter_nonces())
    server, _ = open_session(agent, first_seq=2**32 - 2)
    assert isinstance(agent.receive(command(server, 2**32 - 1), 0), Accepted)
    assert isinstance(agent.receive(command(server, 0), 0), Accepted)
    assert refused(agent.receive(command(server, 2**32 - 1), 0)) == "old"
    assert isinstance(agent.receive(command(server, 1), 0), Accepted)


def test_a_resent_request_keeps_its_offer_waiting() -> None:
    agent = AgentSessions(KEY, counter_nonces())
    server = ServerSession(KEY)
    first = agent.receive(server.request(1, 0), 0)
    assert agent.receive(server.request(2, 0), OFFER_TTL_NS) == first  # waits anew from here
    assert isinstance(first, Offered)
    server.receive(agent.seal(hello(first.session, first.nonce)))
    assert isinstance(agent.receive(command(server, 3), 2 * OFFER_TTL_NS), Accepted)
