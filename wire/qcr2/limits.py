"""qcr2's field ranges: what a command, a sample and a hello may carry.

Counts stay counts on the wire: calibration to SI units is the server's rig file
(sim.params.Sensors); these are the bounds of the raw fields and the agent's description.
"""

from __future__ import annotations

import re

DUTY_SCALE = 32767
"""duty = duty_counts / DUTY_SCALE; duty_counts in -32767..32767 (-32768 is refused)."""
WATCHDOG_MS_MIN = 1
WATCHDOG_MS_MAX = 1000
"""What a command may ask for; the agent applies at most its own --max-watchdog-ms."""
MAX_CHANNELS = 64
CHANNEL_NAME = re.compile(r"[A-Za-z0-9_.\-]{1,32}")
"""A channel name: 1-32 ASCII letters, digits, '_', '.', '-'."""
ADC_BITS_MIN = 1
ADC_BITS_MAX = 32
ADC_RANGE_V_MAX = 100.0
AGENT_KINDS: tuple[str, ...] = ("virtual", "sysfs")
"""Agent kind codes: 1 + index (virtual = 1, sysfs = 2)."""
ROAD_M_MAX = 1.0
"""Largest |road setpoint| [m] (sim.road's amplitude limit)."""
