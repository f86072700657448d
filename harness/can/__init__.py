"""CAN bridge: the loop talks to a real steering wheel / ECU through python-can + cantools.

- :mod:`harness.can.codec`: the DBC (``scmil.dbc``), encoding with alive counter + E2E CRC.
- :mod:`harness.can.bridge`: :class:`CanWheelUnit`, the loop-side unit with frame supervision
  and the safe torque ramp.
- :mod:`harness.can.wheel_sim`: :class:`WheelSimulator`, a steering wheel on the other end of a
  virtual bus, with fault injection (tests and demos).
- :mod:`harness.can.config`: bus and supervision configuration from TOML (``config.toml``).
- :mod:`harness.can.link`: :func:`insert_can_link`, the CAN link inside the scenario loop.
"""
