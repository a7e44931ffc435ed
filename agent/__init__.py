"""The rig agent (`quartercar agent`): authenticated qcr2 commands in over UDP, raw ADC counts out.

``safety`` is its safety as a pure state machine (watchdog, limit latch, e-stop); ``faults``
the fault injection's options and ``injection`` their timing; ``loop`` the UDP loop wiring
them, with the JSON log; ``backend`` the interface of the rig's I/O, ``virtual`` the
simulated rig behind it and ``sysfs`` (with ``board``) a Linux board; ``cli`` the subcommand.
It imports only ``agent``, ``wire``, ``sim``, the standard library and numpy
(docs/design/agent.md §Packages). docs/agents.md describes how to run it; docs/rig-protocol.md
the bytes it speaks.
"""
