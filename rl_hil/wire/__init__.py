"""The wire protocol between the host and a QUBE board: frame codec (``qube.dbc``), slcan line codec, their errors. Pure; shared by both sides."""
