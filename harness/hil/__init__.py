"""Hardware in the loop over CAN: the wheel as its own process, the loop paced to the clock.

``wheel_node`` (``scmil wheel``), ``loop`` (``scmil run --hil``), ``replay`` (``scmil replay``),
``injection`` (``scmil wheel --inject``). See docs/architecture.md, "HiL over CAN".
"""
