"""A test double of Quanser's ``quanser`` Python package (the HIL SDK's Python API): the subset that
``rl_hil.hal.quanser_backend`` calls, with the SDK's names, argument order, buffer types and
``HILError`` behaviour as Quanser's examples show them (``quanser/quanser_sdk_examples``,
``python/hardware``). Behind it is not a USB board but a virtual QUBE-Servo 2 in another process,
``tests/doubles/qube_servo2_usb.py``: the physics of the virtual QUBE, the QUBE's channels and the
HIL watchdog's expiration semantics. A host that dies leaves that process running, as a real board
stays powered when its host is killed.

Put ``tests/doubles`` on ``PYTHONPATH`` and the board's socket in ``QUANSER_DOUBLE_SOCKET``; then
``from quanser.hardware import HIL`` and ``HIL("qube_servo2_usb", "0")`` open the double.
"""
