"""The virtual QUBE device in real time behind a CAN transport (installed as ``rl_hil_sim_bridge``).

It runs :class:`rl_hil.board.virtual_qube.VirtualQube` against absolute monotonic deadlines and
moves its frames over python-can (``virtual`` inside one process, or any interface) or over an
emulated slcan USB–CAN adapter on a pseudo-terminal, which a host opens with python-can's
``slcan`` interface from another process. Entry point: ``rl-hil-virtual-qube``.
"""
