"""What both ends of the rig link share: the wire codecs and the process timing.

``qcr2`` the rig I/O protocol (docs/rig-protocol.md), ``rigsession`` its sessions,
``rigkey`` the key file both ends read, ``qcs1`` the dashboard's stream protocol
(docs/stream-protocol.md), ``realtime`` the real-time scheduling of the processes that own
time (the server's loop and the agent). It imports only ``sim``, the standard library and
numpy (docs/design/agent.md §Packages).
"""
