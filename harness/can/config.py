"""CAN bridge configuration: bus (python-can), bridge options and supervision, from TOML.

The bus is always python-can's own ``can.Bus(interface=..., channel=..., **options)``; which
hardware is used is only a matter of configuration (``config.toml`` documents the common ones).
Errors name the file and the key.
"""

from __future__ import annotations

import math
import socket
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from harness.errors import UserError
from harness.inputs import read_toml

DEFAULT_CONFIG = Path(__file__).with_name("config.toml")


class CanConfigError(UserError):
    """A CAN configuration that cannot be used; the message says what and where."""


@dataclass(frozen=True)
class Supervision:
    """Frame supervision and fault reaction (see ``docs/architecture.md``, CAN bridge).

    timeout_cycles:
        a received frame ID is in timeout when no valid new frame came for this many of its
        cycle times (half a cycle of tolerance for jitter: age > (N - 0.5) cycles).
    max_counter_delta:
        an alive-counter increment of 2..max counts ``delta - 1`` lost frames and is accepted;
        0 is a stale (repeated / frozen) frame, larger is a counter jump; both are faults.
    recovery_frames:
        consecutive valid frames needed on every received ID before assist returns (K).
    ramp_rate, recovery_rate:
        N·m/s; on a fault the sent assist torque falls linearly to zero at ``ramp_rate``;
        after recovery it rises toward the command at ``recovery_rate``.
    """

    timeout_cycles: int = 3
    max_counter_delta: int = 3
    recovery_frames: int = 5
    ramp_rate: float = 10.0
    recovery_rate: float = 10.0

    def __post_init__(self) -> None:
        bad = []
        for key in ("timeout_cycles", "max_counter_delta", "recovery_frames"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                bad.append(f"{key} must be an integer >= 1, got {v!r}")
        if isinstance(self.max_counter_delta, int) and self.max_counter_delta > 14:
            bad.append(
                f"max_counter_delta must be <= 14 (4-bit counter), got {self.max_counter_delta}"
            )
        for key in ("ramp_rate", "recovery_rate"):
            v = getattr(self, key)
            if (
                isinstance(v, bool)
                or not isinstance(v, int | float)
                or not (math.isfinite(v) and v > 0)
            ):
                bad.append(f"{key} must be a positive number of N.m/s, got {v!r}")
        if bad:
            raise CanConfigError("supervision: " + "; ".join(bad))


@dataclass(frozen=True)
class BusConfig:
    """Arguments of ``can.Bus``: ``interface``, ``channel``, optional ``bitrate``, ``options``."""

    interface: str = "virtual"
    channel: str | int = "scmil"
    bitrate: int | None = None
    options: Mapping[str, Any] = field(default_factory=dict)

    def open(self, can_filters: Sequence[Mapping[str, Any]] | None = None) -> can.BusABC:
        """``can.Bus(interface, channel, [bitrate], can_filters, **options)``."""
        kwargs = dict(self.options)
        if self.bitrate is not None:
            kwargs["bitrate"] = self.bitrate
        if can_filters is not None:
            kwargs["can_filters"] = list(can_filters)
        try:
            bus = can.Bus(interface=self.interface, channel=self.channel, **kwargs)
        except Exception as e:  # python-can raises CanError, ImportError, OSError, ValueError
            raise CanConfigError(
                f"cannot open CAN bus interface={self.interface!r} channel={self.channel!r}: "
                f"{type(e).__name__}: {e}"
            ) from e
        sock = getattr(bus, "socket", None)
        if self.interface == "remote" and isinstance(sock, socket.socket):
            # python-can-remote's client leaves Nagle on: two small frames sent back to back
            # would wait for the first one's (delayed) ACK, milliseconds on loopback
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return bus


@dataclass(frozen=True)
class BridgeConfig:
    bus: BusConfig = field(default_factory=BusConfig)
    supervision: Supervision = field(default_factory=Supervision)
    dbc: Path | None = None  # None: harness/can/scmil.dbc
    realtime: bool = False
    step: float | None = None
    steering_ratio: float | None = None


_KEYS = {
    "bus": {"interface", "channel", "bitrate"},  # plus free interface options
    "bridge": {"dbc", "realtime", "step", "steering_ratio"},
    "supervision": {f for f in Supervision.__dataclass_fields__},
    "hil": {"miss_after", "wait_wheel", "max_round_trip", "rt_priority"},  # hil.loop
}


def load_config(path: str | Path = DEFAULT_CONFIG) -> BridgeConfig:
    """Read a bridge configuration TOML (format: ``harness/can/config.toml``)."""
    path = Path(path)
    data = read_toml(path, "CAN config", CanConfigError)
    problems = [f"unknown section [{s}]" for s in data if s not in _KEYS]
    for sec in _KEYS:  # a section given as a value, not a table
        if sec in data and not isinstance(data[sec], dict):
            raise CanConfigError(f"CAN config {path}: [{sec}] must be a table, got "
                                 f"{data[sec]!r}")
    for sec in ("bridge", "supervision", "hil"):
        for key in data.get(sec, {}):
            if key not in _KEYS[sec]:
                problems.append(
                    f"[{sec}] unknown key {key!r} (known: {', '.join(sorted(_KEYS[sec]))})"
                )
    bus = dict(data.get("bus", {}))
    interface = bus.pop("interface", None)
    channel = bus.pop("channel", None)
    bitrate = bus.pop("bitrate", None)
    if not isinstance(interface, str) or not interface:
        problems.append("[bus] interface must be a python-can interface name, e.g. 'socketcan'")
    if not isinstance(channel, str | int) or isinstance(channel, bool):
        problems.append("[bus] channel must be a string or an integer, e.g. 'can0'")
    if bitrate is not None and (
        isinstance(bitrate, bool) or not isinstance(bitrate, int) or bitrate <= 0
    ):
        problems.append(f"[bus] bitrate must be a positive integer (bit/s), got {bitrate!r}")
    br = data.get("bridge", {})
    realtime = br.get("realtime", False)
    if not isinstance(realtime, bool):
        problems.append(f"[bridge] realtime must be true or false, got {realtime!r}")
    step = br.get("step")
    ratio = br.get("steering_ratio")
    for key, v in (("step", step), ("steering_ratio", ratio)):
        if v is not None and (
            isinstance(v, bool)
            or not isinstance(v, int | float)
            or not (math.isfinite(v) and v > 0)
        ):
            problems.append(f"[bridge] {key} must be a positive number, got {v!r}")
    dbc = br.get("dbc")
    if dbc is not None and not isinstance(dbc, str):
        problems.append(f"[bridge] dbc must be a file path string, got {dbc!r}")
    sup = None
    if not problems:
        try:
            sup = Supervision(**data.get("supervision", {}))
        except CanConfigError as e:
            problems.append(str(e).replace("supervision: ", "[supervision] ", 1))
    if problems:
        raise CanConfigError(f"CAN config {path}:\n  - " + "\n  - ".join(problems))
    return BridgeConfig(
        bus=BusConfig(interface, channel, bitrate, bus),
        supervision=sup,
        dbc=None if dbc is None else (path.parent / dbc),
        realtime=realtime,
        step=None if step is None else float(step),
        steering_ratio=None if ratio is None else float(ratio),
    )
