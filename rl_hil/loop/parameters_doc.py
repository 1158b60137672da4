"""``docs/parameters.md``: the tables of every user-settable parameter, generated from their one
declaration (:mod:`rl_hil.config.parameters`), so the page never repeats a default by hand::

    python -m rl_hil.loop.parameters_doc > docs/parameters.md

Two parts: the loop's three ROS 2 nodes (:data:`rl_hil.loop.node_parameters.NODE_PARAMETERS`) and
the device configs (the virtual QUBE board's :class:`~rl_hil.board.virtual_qube.VirtualQubeConfig`
with its nested sections). A test (tests/test_config_files.py) holds the file to this output.
"""

from __future__ import annotations

from rl_hil.board.virtual_qube import VirtualQubeConfig
from rl_hil.config.parameters import declared, mappings, markdown_table, sections
from rl_hil.loop.node_parameters import NODE_PARAMETERS

COMMAND = "python -m rl_hil.loop.parameters_doc > docs/parameters.md"
"""How the page is regenerated (named on the page and in the test's failure message)."""

_NODES = (
    ("plant_node", "rl-hil-plant-node", "read at configure; refused while the node is configured"),
    ("policy_node", "rl-hil-policy-node", "read at configure; a change takes effect at the next configure"),
    ("recorder", "rl-hil-recorder", "read once at start; a bad value stops the node with a message naming it"),
)


def _node_part() -> list[str]:
    parts = []
    for node, command, when in _NODES:
        parts.append(f"## {node}\n")
        parts.append(f"`{command}` (nodes/{node}.py), parameters file `config/{node}.yaml`; {when}.\n")
        parts.append(markdown_table(NODE_PARAMETERS[node]))
    return parts


def _device_part() -> list[str]:
    parts = [
        "## Device configs\n",
        "The virtual QUBE board, `rl-hil-virtual-qube --config FILE` (sim_bridge/main.py), files",
        "`config/devices/virtual_qube*.yaml`: a YAML mapping of the fields of",
        "`rl_hil.board.virtual_qube.VirtualQubeConfig`, with its sections as nested mappings (the same",
        "fields configure the in-process board: the HAL's `sim:`, lockstep's `device:`). Read once at",
        "start; a bad value stops the board with a message naming it. A range `(0, …` excludes 0; one up",
        "to `inf)` takes any finite value, one up to `inf]` takes `inf` too (YAML `.inf`: never).\n",
        "### VirtualQubeConfig\n",
        "The top level of the file.\n",
        markdown_table(declared(VirtualQubeConfig)),
    ]
    for key, cls in sections(VirtualQubeConfig).items():
        parts.append(f"### {cls.__name__}\n")
        parts.append(f"The section `{key}:`.\n")
        parts.append(markdown_table(declared(cls)))
        for name, meaning in mappings(cls).items():
            parts.append(f"`{key}.{name}:` (a mapping, default empty): {meaning}.\n")
    return parts


def parameters_markdown() -> str:
    """``docs/parameters.md``: one section per node, then the device configs, each table generated."""
    parts = [
        "# Node parameters and device configs\n",
        f"Generated from the declarations (`{COMMAND}`;",
        "a test holds this file to them): do not edit by hand. Each parameter is a field of the dataclass",
        "that uses it (`rl_hil.config.parameters.parameter`); a node's ranges are closed and rclpy refuses a",
        "value outside them. The node files `config/<node>.yaml` list the node's parameters at these",
        "defaults, as a template to copy (a test holds every entry to its default; `policy_node.yaml` sets",
        "`policy_file`); a device file under `config/devices/` lists only what it changes.\n",
    ]
    return "\n".join(parts + _node_part() + _device_part())


if __name__ == "__main__":
    print(parameters_markdown(), end="")
