"""Typed configuration: the field checks every config dataclass runs, and the one declaration of each node parameter."""
