"""Hardware abstraction, host side: the Device interface, its backends (in-process ``sim``, python-can ``can``), the host half of the wire protocol and its errors."""
