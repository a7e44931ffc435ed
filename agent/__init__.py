"""The rig agent (`quartercar agent`): authenticated qcr2 commands in over UDP, raw ADC counts out.

``core`` is the event loop (watchdog, limits, e-stop, fault injection, JSON log) and the
Backend interface; ``virtual`` puts the simulated rig behind it; ``cli`` is the subcommand.
docs/agents.md describes how to run it; docs/rig-protocol.md the bytes it speaks.
"""
